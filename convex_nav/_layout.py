"""Fixed-width packing of shapes for the compiled kernels (one float64 row per shape).

Polygons: vertices (counter-clockwise), unit outward edge normals and offsets. Disc intersections:
centres and radii, then the boundary in counter-clockwise order as arcs -- arc m lies on disc
``DI_ARC_OWN[m]`` and runs from corner m to corner m + 1 (cyclically), with the outward unit normals at its
two ends (``DI_NS``, ``DI_NE``) and a flag ``DI_BIG`` (1: the arc turns by more than pi; 2: a whole
circle, one disc). Corner m joins arc m - 1 and arc m; ``DI_OWNER`` holds those two discs.
"""

KIND_POLYGON = 0
KIND_SUPERELLIPSE = 1  # ellipses are superellipses with p = 2
KIND_DISCS = 2

MAX_VERTS = 64
MAX_DISCS = 16
# the boundary of an intersection of k discs has at most 2k - 2 arcs (k >= 2): a cyclic sequence of disc
# indices without a sub-pattern a..b..a..b (two circles cross at most twice)
MAX_CORNERS = 2 * MAX_DISCS
MAX_R = max(MAX_VERTS, MAX_DISCS)  # constraints per shape

ROW = 384
RADIUS = ROW - 1  # bounding radius, every kind
# the kind and the constraint count again (as floats), every kind: the single-pair entry point reads the
# whole shape from its row
KIND_AT = ROW - 3
COUNT_AT = ROW - 2

POLY_V = 0
POLY_N = POLY_V + 2 * MAX_VERTS
POLY_C = POLY_N + 2 * MAX_VERTS

SE_A, SE_B, SE_P = 0, 1, 2

DI_C = 0
DI_R = DI_C + 2 * MAX_DISCS
DI_NCORNER = DI_R + MAX_DISCS
DI_NARC = DI_NCORNER + 1
DI_ARC_OWN = DI_NARC + 1
DI_CORNER = DI_ARC_OWN + MAX_CORNERS
DI_OWNER = DI_CORNER + 2 * MAX_CORNERS
DI_NS = DI_OWNER + 2 * MAX_CORNERS
DI_NE = DI_NS + 2 * MAX_CORNERS
DI_BIG = DI_NE + 2 * MAX_CORNERS

assert POLY_C + MAX_VERTS <= KIND_AT
assert DI_BIG + MAX_CORNERS <= KIND_AT
