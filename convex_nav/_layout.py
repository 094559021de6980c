"""Fixed-width packing of shapes for the compiled kernels (one float64 row per shape)."""

KIND_POLYGON = 0
KIND_SUPERELLIPSE = 1  # ellipses are superellipses with p = 2
KIND_DISCS = 2

MAX_VERTS = 16
MAX_DISCS = 6
MAX_CORNERS = MAX_DISCS * (MAX_DISCS - 1)
MAX_R = max(MAX_VERTS, MAX_DISCS)  # constraints per shape

ROW = 160
RADIUS = ROW - 1  # bounding radius, every kind

POLY_V = 0
POLY_N = POLY_V + 2 * MAX_VERTS
POLY_C = POLY_N + 2 * MAX_VERTS

SE_A, SE_B, SE_P = 0, 1, 2

DI_C = 0
DI_R = DI_C + 2 * MAX_DISCS
DI_NCORNER = DI_R + MAX_DISCS
DI_CORNER = DI_NCORNER + 1
DI_OWNER = DI_CORNER + 2 * MAX_CORNERS

assert POLY_C + MAX_VERTS <= RADIUS
assert DI_OWNER + 2 * MAX_CORNERS <= RADIUS
