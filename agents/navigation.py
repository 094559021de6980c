"""A scripted nominal controller that plans around static obstacles: :class:`Navigator`.

The paper's nominal controllers (:class:`agents.nominal.Proportional`) drive straight at the goal; behind
a wall or a cluster of obstacles that is a local minimum no safety filter can leave (a CBF-QP only
projects). :class:`Navigator` follows, for each robot, the shortest path to its goal on a grid around the
episode's static obstacles instead (:class:`NavigationField`), and shapes its body to the passages on the way:

* **the field**: the free space is every grid cell whose centre is farther than the robot's half-width
  (half of its smallest width: the robot may turn to pass) from every obstacle; one Dijkstra run from the
  goal over the 8-connected cells gives each cell its path length to the goal and its next cell on the
  path. Cells near obstacles cost more (``1 + soft`` at the obstacle's inflated boundary, falling off
  linearly over ``falloff`` times the robot's bounding radius), so paths keep to the middle of passages and
  meet a doorway head on, and cells within ``narrow`` of the half-width cost up to ``BLOCKED_COST`` (the
  shield keeps its margin from every obstacle, so a gap only the bare body fits through is a last resort); cells closer than the half-width cost ``BLOCKED_COST`` per metre (a robot pushed
  there by the shield is led out), cells inside obstacles are not traversable.
* **the path**: the robot heads ``lookahead`` metres along the direction of steepest descent of the path
  length (sampled on a circle of radius ``RING``), or for the goal when it is closer than that.
* **passages**: when the narrowest point of the path within two bounding radii ahead is narrower than the
  bounding radius (a doorway), the robot follows the passage's centre line instead (the line through the
  widest point across it, along it), and an integrator turns so that its smallest width lies across the
  passage, slowing down while it is not yet aligned (elongated integrators, half-width below ``ELONGATED``
  times the bounding radius, turn their long axis along the path everywhere near obstacles).
* **models**: integrators (eq. (36)) move at ``min(v_max, k_p * path length)`` towards the heading point;
  unicycles (eq. (37)) use the polar control-Lyapunov law of :class:`~agents.nominal.Proportional` on the
  heading point, turning in place near obstacles (closer than the bounding radius plus ``near``; ``v = 0``:
  the shield may then back them up to make room) while the heading error's cosine is below
  ``turn_in_place``; before a passage its body does not fit through at its
  current heading, a unicycle backs away until it is at least ``back_up`` beyond its bounding radius from
  it, so that it has room to turn its body along the axis, and turns its heading onto the axis meanwhile; a unicycle turning in place near an obstacle
  (closer than its bounding radius plus ``room``) drives along its heading away from it meanwhile (the
  shield certifies a turn there only with some translation away). Without obstacles the paths are straight lines.
* **parked robots**: a robot at its goal (within ``parked_within``) is kept out of the others' paths -- in
  their fields the cells within its bounding radius plus their half-width plus ``keep_out`` of its goal
  cost ``BLOCKED_COST`` -- so that robots on their way go round it rather than push it off its goal
  (``keep_out=None``: static obstacles only).

The fields are built once per episode (when the obstacles or goals change), and again for the robots on
their way whenever the set of parked robots changes (one Dijkstra run per robot, ~40 ms on the grid of
``random`` with 4 obstacles); a step costs a few microseconds per robot beyond the model's arithmetic. Scenarios with goal headings keep the paper's
heading control (``-k_theta`` times the heading error) within ``heading_near`` of the goal.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from convex_nav.dynamics import Integrator, Unicycle, wrap_angle

Array = NDArray[np.float64]

__all__ = ["BLOCKED_COST", "ELONGATED", "GUIDANCE_FEATURES", "EnvGuidance", "Guidance", "PlannerActions", "guidance_scale", "guided_space", "unguided_space", "PASSAGE_CANDIDATES", "RING", "NavigationField", "Navigator", "half_width", "polygon_signed_distance"]

BLOCKED_COST = 20.0
"""Cost per metre of cells closer to an obstacle than the robot's half-width (leaving them is cheap)."""

ELONGATED = 0.8
"""An integrator turns its long axis along its path only when its half-width is below this fraction of its
bounding radius (rounder bodies gain nothing from turning)."""

EXACT_WITHIN = 6.0
"""Cells within this distance (m) of an obstacle's bounding disc get their exact distance to it."""

PASSAGE_CANDIDATES = 8
"""How many of the narrowest points ahead on a path are tested for being a passage (closed in on both sides)."""

RING = 0.4
"""Radius (m) of the circle on which the direction of steepest descent of the path length is sampled."""
_RING = np.stack([np.cos(2 * np.pi * np.arange(32) / 32), np.sin(2 * np.pi * np.arange(32) / 32)], axis=1)

_NEIGHBOURS = ((1, 0), (0, 1), (1, 1), (1, -1))  # the 8-connected grid's edges, each once


def polygon_signed_distance(points: Array, vertices: Array) -> Array:
    """Signed distance of ``points`` (N, 2) to the convex polygon ``vertices`` (k, 2, counter-clockwise,
    world frame): the Euclidean distance outside, minus the distance to the boundary inside."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    rel = points[:, None, :] - vertices[None]
    t = np.clip((rel * edges[None]).sum(-1) / (edges * edges).sum(-1)[None], 0.0, 1.0)
    foot = rel - t[..., None] * edges[None]
    dist = np.sqrt((foot * foot).sum(-1)).min(axis=1)
    inside = (edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0] >= 0.0).all(axis=1)
    return np.where(inside, -dist, dist)


_WIDTHS: dict[int, tuple[Any, tuple[float, float]]] = {}


def half_width(shape: Any, directions: int = 180) -> tuple[float, float]:
    """(half of the smallest width, body-frame angle of the direction in which it is measured) of a shape,
    from its boundary points; the body's long axis is perpendicular to that direction (cached per shape:
    shapes are immutable)."""
    got = _WIDTHS.get(id(shape))
    if got is not None and got[0] is shape and directions == 180:
        return got[1]
    pts = shape.boundary(256)
    ang = np.linspace(0.0, np.pi, directions, endpoint=False)
    proj = pts @ np.stack([np.cos(ang), np.sin(ang)])
    widths = proj.max(axis=0) - proj.min(axis=0)
    k = int(np.argmin(widths))
    out = (0.5 * float(widths[k]), float(ang[k]))
    if directions == 180:
        _WIDTHS[id(shape)] = (shape, out)
    return out


@njit(cache=True)
def _bilinear(values: Array, points: Array, m: int, origin: float, resolution: float) -> Array:  # pragma: no cover
    """:meth:`_Grid.sample` (compiled: the planner samples its fields ~25 times per robot and step)."""
    out = np.empty(points.shape[0])
    top = m - 1 - 1e-9
    for k in range(points.shape[0]):
        ux = min(max((points[k, 0] - origin) / resolution, 0.0), top)
        uy = min(max((points[k, 1] - origin) / resolution, 0.0), top)
        i = int(np.floor(ux))
        j = int(np.floor(uy))
        fx = ux - i
        fy = uy - j
        out[k] = ((values[i * m + j] * (1 - fx) + values[(i + 1) * m + j] * fx) * (1 - fy)
                  + (values[i * m + j + 1] * (1 - fx) + values[(i + 1) * m + j + 1] * fx) * fy)
    return out


@njit(cache=True)
def _trace(p: Array, cell: int, length: float, steps: int, next_cell: NDArray[np.int64], points: Array,
           reachable: NDArray[np.bool_], goal: Array) -> Array:  # pragma: no cover
    """:meth:`NavigationField.trace` (compiled)."""
    out = np.empty((steps + 1, 2))
    out[0] = p
    k = 1
    travelled = 0.0
    while steps > 0 and travelled < length:
        nxt = next_cell[cell]
        if nxt < 0:
            break
        travelled += np.hypot(points[nxt, 0] - out[k - 1, 0], points[nxt, 1] - out[k - 1, 1])
        out[k] = points[nxt]
        k += 1
        cell = nxt
        steps -= 1
    if next_cell[cell] < 0 and reachable[cell] and k > 1:
        out[k - 1] = goal  # the path ends at the goal itself
    return out[:k]


class _Grid:
    """Square grid of cell centres ``origin + resolution * (i, j)`` and the obstacles' clearance on it."""

    def __init__(self, obstacles: Any, obstacle_poses: Array, half_extent: float, resolution: float):
        self.resolution = float(resolution)
        self.origin = -float(half_extent)
        self.m = int(np.ceil(2.0 * half_extent / resolution)) + 1
        g = self.origin + self.resolution * np.arange(self.m)
        gx, gy = np.meshgrid(g, g, indexing="ij")
        self.points = np.stack([gx.ravel(), gy.ravel()], axis=1)
        clear = np.full(self.points.shape[0], np.inf)
        for ob, pose in zip(obstacles, obstacle_poses):
            c, s = np.cos(pose[2]), np.sin(pose[2])
            world = ob.vertices @ np.array([[c, s], [-s, c]]) + pose[:2]
            # exact where it can matter; beyond EXACT_WITHIN of the bounding disc, the distance to the disc
            # (a lower bound of the distance to the polygon, already larger than every threshold used)
            disc = np.hypot(*(self.points - pose[:2]).T) - ob.bounding_radius
            near = disc < EXACT_WITHIN
            d = disc.copy()
            d[near] = polygon_signed_distance(self.points[near], world)
            clear = np.minimum(clear, d)
        self._graph: Any = None
        self.clearance = clear
        """Signed distance of every cell centre to the nearest obstacle (inf without obstacles; beyond
        ``EXACT_WITHIN`` of an obstacle's bounding disc a lower bound of it)."""

    def graph(self) -> tuple[NDArray[np.int64], NDArray[np.int64], Array, NDArray[np.int64], NDArray[Any], NDArray[Any]]:
        """The 8-connected graph of the cells outside every obstacle, shared by every robot's field (built
        once): each edge once as (first cell, second cell, length), and the symmetric sparse matrix's layout
        -- ``order``, ``indices``, ``indptr``: the matrix of both directions' weights ``concatenate([w, w])``
        is ``csr_matrix((concatenate([w, w])[order], indices, indptr))``, with sorted indices."""
        if self._graph is None:
            m = self.m
            open_ = self.clearance > 0.0
            idx = np.arange(m * m).reshape(m, m)
            rows, cols, steps = [], [], []
            for di, dj in _NEIGHBOURS:
                j0, j1 = (0, m - dj) if dj >= 0 else (-dj, m)
                a = idx[0:m - di, j0:j1].ravel()
                b = idx[di:m, j0 + dj:j1 + dj].ravel()
                ok = open_[a] & open_[b]
                rows.append(a[ok])
                cols.append(b[ok])
                steps.append(np.full(int(ok.sum()), self.resolution * float(np.hypot(di, dj))))
            r, c, step = (np.concatenate(v) for v in (rows, cols, steps))
            E = r.size
            # where each of the 2E directed entries lands in the sorted CSR layout (no cell pair twice)
            layout = csr_matrix((np.arange(1, 2 * E + 1, dtype=np.float64), (np.concatenate([r, c]), np.concatenate([c, r]))),
                                shape=(m * m, m * m))
            layout.sort_indices()
            order = layout.data.astype(np.int64) - 1
            self._graph = (r, c, step, order, layout.indices, layout.indptr)
        return self._graph

    def index(self, p: Array) -> int:
        """The cell nearest to the point ``p`` (clamped to the grid)."""
        i = int(np.clip(np.rint((p[0] - self.origin) / self.resolution), 0, self.m - 1))
        j = int(np.clip(np.rint((p[1] - self.origin) / self.resolution), 0, self.m - 1))
        return i * self.m + j

    def sample(self, values: Array, points: Array) -> Array:
        """Bilinear interpolation of per-cell ``values`` at ``points`` (N, 2) (clamped to the grid)."""
        return _bilinear(np.ascontiguousarray(values, dtype=np.float64),
                         np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2), self.m, self.origin,
                         self.resolution)


class NavigationField:
    """Shortest paths to one goal around static obstacles for a robot of a given half-width (module
    docstring): ``distance`` per cell and the next cell on each cell's path (``next_cell``)."""

    def __init__(self, grid: _Grid, goal: Array, half_width: float, soft: float, falloff: float,
                 narrow: float = 0.0, keep_out: list[tuple[Array, float]] | None = None):
        self.grid = grid
        m = grid.m
        clear = grid.clearance
        free = clear > half_width
        open_ = clear > 0.0  # outside every obstacle
        cost = np.where(free, 1.0 + soft * np.clip((half_width + falloff - clear) / falloff, 0.0, 1.0), BLOCKED_COST)
        if narrow > 0.0:  # free, but within ``narrow`` of the half-width: rising linearly to BLOCKED_COST
            band = free & (clear < half_width + narrow)
            ramp = (half_width + narrow - clear[band]) / narrow
            cost[band] = np.maximum(cost[band], 1.0 + soft + (BLOCKED_COST - 1.0 - soft) * ramp)
        for centre, reach in keep_out or ():  # (discs around other robots parked at their goals)
            near = np.hypot(grid.points[:, 0] - centre[0], grid.points[:, 1] - centre[1]) < reach
            cost[near] = np.maximum(cost[near], BLOCKED_COST)
        r, c, step, order, indices, indptr = grid.graph()
        w = step * 0.5 * (cost[r] + cost[c])
        graph = csr_matrix((np.concatenate([w, w])[order], indices, indptr), shape=(m * m, m * m))
        self.goal = np.asarray(goal, dtype=np.float64)
        start = grid.index(self.goal)
        if not free[start]:  # a goal beside an obstacle: from the nearest free cell
            cand = np.flatnonzero(free if free.any() else open_)
            start = int(cand[np.argmin(((grid.points[cand] - self.goal) ** 2).sum(axis=1))]) if cand.size else start
        dist, pred = dijkstra(graph, indices=start, directed=False, return_predecessors=True)
        dist = dist + float(np.hypot(*(grid.points[start] - self.goal)))
        unreachable = ~np.isfinite(dist)
        self.reachable = ~unreachable
        # unreachable cells (inside obstacles, enclosed pockets): far, so that interpolation leads away
        dist[unreachable] = 1e6
        self.distance = dist
        """Path length (cost-weighted, m) from each cell to the goal."""
        pred[pred < 0] = -1
        self.next_cell = pred
        """The next cell on each cell's path to the goal (-1 at the goal and for unreachable cells)."""

    def trace(self, p: Array, length: float) -> Array:
        """Points of the path from ``p`` for ``length`` metres (one per cell, (k, 2), at least ``p`` itself)."""
        g = self.grid
        return _trace(np.asarray(p, dtype=np.float64), g.index(p), float(length),
                      max(1, int(np.ceil(length / g.resolution))), self.next_cell, g.points, self.reachable,
                      self.goal)

    def heading_point(self, p: Array, lookahead: float) -> tuple[Array, float]:
        """(the point ``lookahead`` metres from ``p`` in the direction of steepest descent of the path length
        -- the lowest of 32 points on a circle of radius ``RING`` about ``p`` -- or the goal when it is
        closer; the path length from ``p``)."""
        p = np.asarray(p, dtype=np.float64)
        here = float(self.grid.sample(self.distance, p[None])[0])
        if here >= 1e5:  # off the graph (inside an obstacle or an enclosed pocket): straight at the goal
            return self.goal, float(np.hypot(*(self.goal - p)))
        if here <= lookahead:
            return self.goal, here
        ring = self.grid.sample(self.distance, p[None] + RING * _RING)
        return p + lookahead * _RING[int(np.argmin(ring))], here

    def passage(self, p: Array, length: float, narrower_than: float) -> tuple[Array, Array, float] | None:
        """(unit axis along the path, centre point, clearance there) of the narrowest point of the path within ``length``
        ahead whose clearance is below ``narrower_than`` and which obstacles close in on both sides (within
        30 degrees of opposite directions; of the ``PASSAGE_CANDIDATES`` narrowest points), else None. The axis is perpendicular to the line
        between the two nearest obstacle points on either side;
        the centre is the widest point across."""
        g = self.grid
        pts = self.trace(p, length)
        if pts.shape[0] < 2:
            return None
        c = g.sample(g.clearance, pts)
        ang = 2.0 * np.pi * np.arange(72) / 72
        E = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        for k in np.argsort(c, kind="stable")[:PASSAGE_CANDIDATES]:
            if not c[k] < narrower_than:
                return None
            q = pts[k]
            ring = g.sample(g.clearance, q[None] + 1.05 * max(float(c[k]), g.resolution) * E)
            k1 = int(np.argmin(ring))
            other = np.abs(wrap_angle(ang - ang[k1] - np.pi)) <= np.pi / 6
            k2 = int(np.flatnonzero(other)[np.argmin(ring[other])])
            if ring[k2] <= 0.25 * float(c[k]):  # obstacles on both sides: a passage (else a wall or a corner)
                break
        else:
            return None
        ahead = pts[min(k + 1, pts.shape[0] - 1)] - pts[max(k - 1, 0)]
        normal = E[k1] - E[k2]
        nn = float(np.hypot(*normal))
        if nn < 1e-9:
            return None
        normal /= nn
        axis = np.array([-normal[1], normal[0]])
        if axis @ ahead < 0.0:
            axis = -axis
        across = np.linspace(-narrower_than, narrower_than, 81)
        line = q[None] + across[:, None] * normal[None]
        across_clearance = g.sample(g.clearance, line)
        best = int(np.argmax(across_clearance))
        return axis, line[best], float(across_clearance[best])


@dataclass
class Navigator:
    """Path-following nominal controller around static obstacles (module docstring). Stateful (the fields of
    the current episode): one instance per environment; :meth:`reset` forgets them."""

    k_p: float = 1.0
    """Integrators: speed per metre of remaining path (saturated at the input bound)."""
    k_theta: float = 2.0
    """Integrators: turn rate per radian of heading error."""
    k_rho: float = 0.6
    """Unicycles: forward speed per metre of remaining path (polar law)."""
    k_alpha: float = 1.5
    """Unicycles: turn rate per radian of heading error (polar law)."""
    resolution: float = 0.1
    """Grid cell size (m)."""
    soft: float = 3.0
    """Extra cost per metre at an obstacle's inflated boundary (keeps paths in the middle of passages)."""
    falloff: float = 2.0
    """Distance over which the extra cost falls off, in bounding radii of the robot."""
    lookahead: float = 1.0
    """Distance (m) of the heading point ahead on the path."""
    turn_in_place: float = 0.95
    """Unicycles near obstacles turn in place while the cosine of their heading error is below this."""
    near: float = 1.5
    """Near an obstacle: closer than the robot's bounding radius plus this (m)."""
    back_up: float = 0.8
    """Unicycles keep at least their bounding radius plus this (m) from a passage they do not fit through at
    their heading."""
    room: float = 0.5
    """Unicycles turning in place nearer to an obstacle than their bounding radius plus this (m) drive away
    from it along their heading while they turn."""
    clearance: float = 0.35
    """... fit: half the body's extent across the passage plus this (m; at least the shield's margin, sqrt of
    its ``margin`` in m^2) within the passage's clearance."""
    narrow: float = 0.5
    """Cells closer to an obstacle than the half-width plus this (m) cost more, rising linearly from ``1 +
    soft`` to ``BLOCKED_COST`` at the half-width: a gap that the bare body passes but that the shield's
    margin (sqrt(0.1) ~ 0.32 m from every obstacle by default) closes is taken only when the way round is
    much longer."""
    heading_near: float = 1.0
    """With goal headings: within this distance (m) of the goal the heading is driven to the goal heading."""
    keep_out: float | None = 0.3
    """Robots parked at their goal (within ``parked_within`` of it) are kept out of the others' paths: in the
    field of every other robot, cells within the parked robot's bounding radius plus that robot's half-width
    plus this (m) of the parked robot's goal cost ``BLOCKED_COST`` (passable, as a last resort). None: the
    fields see the static obstacles only."""
    parked_within: float = 0.5
    """A robot this close (m) to its goal counts as parked (the environment's default goal tolerance)."""
    margin: float = 5.0
    """The grid extends this far (m) beyond every goal and obstacle (robots beyond it follow the field at
    its border)."""

    def __post_init__(self) -> None:
        for name in ("k_p", "k_theta", "k_rho", "k_alpha", "resolution", "falloff", "lookahead", "margin",
                     "parked_within"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        optional = ("keep_out",) if self.keep_out is not None else ()  # (None: no keep-out)
        for name in ("soft", "heading_near", "back_up", "clearance", "room", "near", "narrow") + optional:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
        if not -1.0 <= self.turn_in_place <= 1.0:
            raise ValueError(f"turn_in_place: must be a cosine in [-1, 1], got {self.turn_in_place!r}")
        self.reset()

    def reset(self) -> None:
        """Forget the episode's fields (they are rebuilt when the obstacles or goals differ anyway)."""
        self._key: tuple[Any, ...] | None = None
        self._fields: list[NavigationField] | None = None
        self._widths: list[tuple[float, float]] = []
        self._boundaries: list[Array] = []
        self._parked: frozenset[int] = frozenset()

    def fields(self, world: Any) -> list[NavigationField] | None:
        """The fields of ``world``'s robots (None without obstacles: straight lines), built when first asked;
        with ``keep_out``, those of the robots not parked are rebuilt when the set of parked robots changes."""
        key = (tuple(id(o) for o in world.obstacles), np.asarray(world.obstacle_poses).tobytes(),
               np.asarray(world.goals).tobytes(), tuple(id(s) for s in world.shapes))
        if key != self._key:
            self._key = key
            self._widths = [half_width(s) for s in world.shapes]
            self._boundaries = [s.boundary(64) for s in world.shapes]
            self._fields = None
            if len(world.obstacles):
                # the episode's goals and obstacles only (not the poses now: the same fields whenever built)
                reach = [np.abs(world.goals).max(),
                         max(np.abs(p[:2]).max() + o.bounding_radius for o, p in zip(world.obstacles,
                                                                                     world.obstacle_poses))]
                grid = _Grid(world.obstacles, np.asarray(world.obstacle_poses), max(reach) + self.margin,
                             self.resolution)
                self._fields = [self._field(grid, world, i) for i in range(len(world.shapes))]
                self._parked = frozenset()
        if self._fields is not None and self.keep_out is not None:
            goals = np.asarray(world.goals, dtype=np.float64)
            d = np.hypot(*(np.asarray(world.poses)[:, :2] - goals).T)
            parked = frozenset(np.flatnonzero(d < self.parked_within).tolist())
            if parked != self._parked:
                self._parked = parked
                grid = self._fields[0].grid  # (one grid for every robot's field)
                for i in sorted(set(range(len(world.shapes))) - parked):
                    keep = [(goals[j], world.shapes[j].bounding_radius + self._widths[i][0] + self.keep_out)
                            for j in sorted(parked)]
                    self._fields[i] = self._field(grid, world, i, keep)
        return self._fields

    def _field(self, grid: _Grid, world: Any, i: int, keep_out: list[tuple[Array, float]] | None = None
               ) -> NavigationField:
        """Robot ``i``'s field on ``grid`` (``keep_out``: the discs of the robots parked, :class:`NavigationField`)."""
        return NavigationField(grid, world.goals[i], self._widths[i][0], self.soft,
                               self.falloff * world.shapes[i].bounding_radius, self.narrow, keep_out)

    def __call__(self, world: Any) -> Array:
        n = len(world.agents)
        U = np.zeros((n, max(d.input_dim for d in world.dynamics)))
        fields = self.fields(world)
        headings = getattr(world, "goal_headings", None)
        for i, dyn in enumerate(world.dynamics):
            x = world.poses[i]
            goal = world.goals[i]
            to_goal = float(np.hypot(*(goal - x[:2])))
            radius = world.shapes[i].bounding_radius
            target, remaining, passage = goal, to_goal, None
            if fields is not None:
                target, remaining = fields[i].heading_point(x[:2], self.lookahead)
                passage = fields[i].passage(x[:2], 2.0 * radius, radius)
                if passage is not None:  # follow the passage's centre line
                    axis, centre, _ = passage
                    target = centre + (float((x[:2] - centre) @ axis) + self.lookahead) * axis
            lo, hi = np.asarray(dyn.u_low, float), np.asarray(dyn.u_high, float)
            near = fields is not None and float(fields[i].grid.sample(fields[i].grid.clearance, x[None, :2])[0]) < \
                radius + self.near
            if isinstance(dyn, Unicycle):
                U[i, :2] = self._unicycle(x, target, remaining, to_goal, near, lo, hi)
                if fields is not None and U[i, 0] == 0.0 and to_goal >= 1e-3:
                    U[i, :2] = self._make_room(x, U[i, :2], fields[i].grid, radius, lo, hi)
                if passage is not None:
                    U[i, :2] = self._back_up(x, U[i, :2], passage, radius, self._boundaries[i], lo, hi)
            elif isinstance(dyn, Integrator):
                hd = None if headings is None else float(headings[i])
                hw, angle = self._widths[i]
                U[i, :3] = self._integrator(x, target, remaining, to_goal, passage, angle, hw < ELONGATED * radius,
                                            hd, near, lo, hi)
            else:
                raise ValueError(f"world.dynamics[{i}]: no nominal controller for {type(dyn).__name__}")
        return U

    def _unicycle(self, x: Array, target: Array, remaining: float, to_goal: float, near_obstacles: bool,
                  lo: Array, hi: Array) -> Array:
        e = target - x[:2]
        if to_goal < 1e-3 or not np.any(e):
            return np.zeros(2)
        a = float(wrap_angle(np.arctan2(e[1], e[0]) - x[2]))
        ca = np.cos(a)
        v = self.k_rho * max(remaining, 0.5 * float(np.hypot(*e))) * ca
        if near_obstacles and self.turn_in_place < 1.0:
            v *= max(0.0, (abs(ca) - self.turn_in_place) / (1.0 - self.turn_in_place))
        w = self.k_alpha * a + self.k_rho * np.sin(a) * ca
        return np.clip(np.array([v, w]), lo, hi)

    def _make_room(self, x: Array, u: Array, grid: _Grid, radius: float, lo: Array, hi: Array) -> Array:
        """A unicycle turning in place closer to an obstacle than its bounding radius plus ``room``: drive along
        its heading, forwards or backwards, whichever way the obstacles' clearance grows, at ``k_rho`` m/s per
        metre missing (near an obstacle the shield certifies a turn only with some translation away from it)."""
        e = 0.5 * grid.resolution
        probe = x[:2][None] + np.array([[e, 0.0], [-e, 0.0], [0.0, e], [0.0, -e], [0.0, 0.0]])
        c = grid.sample(grid.clearance, probe)
        missing = radius + self.room - float(c[4])
        if missing <= 0.0:
            return u
        grad = np.array([c[0] - c[1], c[2] - c[3]])
        along = float(grad @ np.array([np.cos(x[2]), np.sin(x[2])]))
        if along == 0.0:
            return u
        return np.clip(np.array([np.sign(along) * self.k_rho * missing, u[1]]), lo, hi)

    def _back_up(self, x: Array, u: Array, passage: tuple[Array, Array, float], radius: float, boundary: Array,
                 lo: Array, hi: Array) -> Array:
        """A unicycle before a passage that its body does not fit through at its current heading (half its
        extent across the passage plus ``clearance`` exceeds the passage's clearance) and that is too close to
        turn there (nearer than its bounding radius plus ``back_up`` along the axis): back away from the
        passage at ``k_rho`` m/s per metre missing, turning its heading onto the axis at ``k_alpha`` per radian."""
        axis, centre, room = passage
        s = float((x[:2] - centre) @ axis)  # negative before the passage
        missing = radius + self.back_up + s
        if s >= 0.0 or missing <= 0.0:
            return u
        c, sn = np.cos(x[2]), np.sin(x[2])
        across = boundary @ np.array([[c, sn], [-sn, c]]) @ np.array([-axis[1], axis[0]])
        if 0.5 * float(across.max() - across.min()) + self.clearance < room:
            return u  # it fits as it is
        toward = float(np.array([c, sn]) @ axis)
        v = -np.sign(toward) * self.k_rho * missing if toward != 0.0 else 0.0
        # turn the body along the axis (forwards through the passage), not only towards the heading point
        w = -self.k_alpha * float(wrap_angle(x[2] - np.arctan2(axis[1], axis[0])))
        return np.clip(np.array([v, w]), lo, hi)

    def _integrator(self, x: Array, target: Array, remaining: float, to_goal: float,
                    passage: tuple[Array, Array] | None, width_angle: float, elongated: bool,
                    goal_heading: float | None, near_obstacles: bool, lo: Array, hi: Array) -> Array:
        e = target - x[:2]
        norm = float(np.hypot(*e))
        speed = min(float(min(hi[0], hi[1])), self.k_p * remaining)
        v = e / norm * speed if norm > 0 else np.zeros(2)
        w = 0.0
        if goal_heading is not None and to_goal <= self.heading_near:
            w = -self.k_theta * float(wrap_angle(x[2] - goal_heading))
        elif near_obstacles and elongated and speed > 1e-3 and norm > 0:
            # the smallest width across the motion (or across the passage): the long axis along it
            along = passage[0] if passage is not None else e / norm
            want = float(np.arctan2(along[1], along[0])) + np.pi / 2 - width_angle
            err = 0.5 * float(wrap_angle(2.0 * (x[2] - want)))  # the body is symmetric under a half turn
            w = -self.k_theta * err
            if passage is not None:
                v = v * max(0.1, 1.0 - abs(err) / 0.3)
        return np.clip(np.array([v[0], v[1], w]), lo, hi)


GUIDANCE_FEATURES = 3
"""Entries :class:`Guidance` appends to each agent's observation."""


class Guidance:
    """The path a :class:`Navigator` would take, as observation features for a learned policy: per agent the
    unit direction to its heading point in its body frame (2) and its remaining path length divided by
    ``scale`` (the clients pass twice the scenario's extent), clipped to [0, 1] (1).

    ``reset_world(w, world)`` builds world ``w``'s fields (once per episode); ``features(w, poses)`` gives
    ``(n, GUIDANCE_FEATURES)`` float32 for the poses (n, 3) of that world. The features depend only on the
    static obstacles and the goals of the episode and on the poses, so a policy trained with them acts the
    same in any client that rebuilds them (``agents.policy.SB3Policy`` does, when its ``policy.json`` says so).
    """

    def __init__(self, num_worlds: int = 1, scale: float = 10.0, navigator: Navigator | None = None):
        """``navigator``: the planner's settings (default: :class:`Navigator` on a 0.2 m grid, enough for a
        direction and cheap to rebuild at every reset, around the static obstacles only: the fields are
        built once, at the reset)."""
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, int) or num_worlds < 1:
            raise ValueError(f"num_worlds: must be an integer >= 1, got {num_worlds!r}")
        if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale: must be a finite number > 0, got {scale!r}")
        self.scale = float(scale)
        self._base = navigator or Navigator(resolution=0.2, keep_out=None)
        self._worlds: list[tuple[list[NavigationField] | None, Array]] = [(None, np.zeros((0, 2)))] * num_worlds

    def reset_world(self, w: int, world: Any) -> None:
        """World ``w``'s fields for the episode of ``world`` (a :class:`convex_nav.env.World`)."""
        nav = Navigator(**{f: getattr(self._base, f) for f in self._base.__dataclass_fields__})
        self._worlds[w] = (nav.fields(world), np.array(world.goals, dtype=np.float64, copy=True))

    def append(self, obs: NDArray[Any], poses: Array, worlds: Any = None) -> NDArray[np.float32]:
        """``obs`` (B, n, d) of every world with the features of ``poses`` (B, n, 3) appended, (B, n, d +
        GUIDANCE_FEATURES) float32; only ``worlds`` (indices; default all) get features, the others zeros."""
        B, n, d = obs.shape
        out = np.zeros((B, n, d + GUIDANCE_FEATURES), dtype=np.float32)
        out[..., :d] = obs
        for w in (range(B) if worlds is None else worlds):
            out[w, :, d:] = self.features(int(w), poses[w])
        return out

    def features(self, w: int, poses: Array) -> NDArray[np.float32]:
        """(n, GUIDANCE_FEATURES) of world ``w`` at ``poses`` (n, 3)."""
        fields, goals = self._worlds[w]
        n = goals.shape[0]
        out = np.empty((n, GUIDANCE_FEATURES), dtype=np.float32)
        for i in range(n):
            x = poses[i]
            if fields is None:
                target, remaining = goals[i], float(np.hypot(*(goals[i] - x[:2])))
            else:
                target, remaining = fields[i].heading_point(x[:2], self._base.lookahead)
            e = target - x[:2]
            norm = float(np.hypot(*e))
            c, s = np.cos(x[2]), np.sin(x[2])
            body = np.array([c * e[0] + s * e[1], -s * e[0] + c * e[1]]) / norm if norm > 1e-12 else np.zeros(2)
            out[i, :2] = body
            out[i, 2] = min(1.0, remaining / self.scale)
        return out


class EnvGuidance:
    """:class:`Guidance` features for the current episode of a PettingZoo env of this package (wrapped or not):
    what a policy trained with guided observations appends to the env's observations at evaluation. The
    fields are rebuilt when the episode's obstacles or goals change."""

    def __init__(self, scale: float):
        self.scale = float(scale)
        self._guidance: Guidance | None = None
        self._key: Any = None

    def __call__(self, env: Any, agents: list[str]) -> NDArray[np.float32]:
        """(len(agents), GUIDANCE_FEATURES) for ``agents`` of ``env`` now."""
        world = env.unwrapped.world
        key = (tuple(id(o) for o in world.obstacles), world.obstacle_poses.tobytes(), world.goals.tobytes())
        if self._guidance is None or key != self._key:
            self._guidance = Guidance(1, scale=self.scale)
            self._guidance.reset_world(0, world)
            self._key = key
        feats = self._guidance.features(0, world.poses)
        index = {a: i for i, a in enumerate(world.agents)}
        return feats[[index[a] for a in agents]]


class PlannerActions:
    """The :class:`Navigator`'s joint actions (normalised, as the env takes them) for each of ``num_worlds``
    worlds: the base of a *residual* policy (``train.ppo --residual``), whose own output is added to them.

    ``reset_world(w, world)`` starts world ``w``'s episode (a :class:`convex_nav.env.World`: its goals,
    obstacles and shapes); ``actions(w, poses, env)`` gives the ``(n, M)`` actions at ``poses`` (n, 3), with
    ``env`` (any env of this package) mapping the planner's physical inputs to actions. One Navigator per world,
    the ``nominal`` controller of ``train.evaluate`` without the keep-out of parked robots (``keep_out=None``:
    the planner the residual recipes of the README were trained on), so a residual policy whose output is
    zero acts exactly as that planner."""

    def __init__(self, num_worlds: int = 1):
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, int) or num_worlds < 1:
            raise ValueError(f"num_worlds: must be an integer >= 1, got {num_worlds!r}")
        self._navigators = [Navigator(keep_out=None) for _ in range(num_worlds)]
        self._worlds: list[Any] = [None] * num_worlds

    def reset_world(self, w: int, world: Any) -> None:
        """World ``w``'s episode is ``world``'s (its Navigator rebuilds its fields when they differ)."""
        self._worlds[w] = world

    def actions(self, w: int, poses: Array, env: Any) -> Array:
        world = self._worlds[w]
        if world is None:
            raise RuntimeError(f"PlannerActions: world {w} has no episode (call reset_world first)")
        U = self._navigators[w](dataclasses.replace(world, poses=np.asarray(poses, dtype=np.float64)))
        raw = env.unwrapped
        return np.asarray(raw.inputs_to_actions(U[:, : raw.action_dim]), dtype=np.float64)


def guidance_scale(entry: Any, where: str) -> float:
    """The ``scale`` of a saved policy's ``"guidance"`` entry (``{"scale": number}``, written by the trainers
    for guided observations), or ``ValueError`` naming ``where`` (the file) when it is unreadable."""
    if not isinstance(entry, dict) or not isinstance(entry.get("scale"), (int, float)):
        raise ValueError(f"policy: {where} has an unreadable 'guidance' entry")
    return float(entry["scale"])

def guided_space(space: Any) -> Any:
    """The observation ``space`` (a Box) with the :class:`Guidance` features' bounds appended."""
    import gymnasium

    low = np.concatenate([space.low, np.array([-1.0, -1.0, 0.0], dtype=space.dtype)])
    high = np.concatenate([space.high, np.ones(GUIDANCE_FEATURES, dtype=space.dtype)])
    return gymnasium.spaces.Box(low, high, dtype=space.dtype)


def unguided_space(space: Any) -> Any:
    """The inverse of :func:`guided_space`: ``space`` without its last ``GUIDANCE_FEATURES`` entries."""
    import gymnasium

    k = space.shape[0] - GUIDANCE_FEATURES
    return gymnasium.spaces.Box(space.low[:k], space.high[:k], dtype=space.dtype)
