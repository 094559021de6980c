"""The distance core's shape kinds, one module each: what the compiled narrow phase
(:mod:`convex_nav._kernels`) asks of a shape, given its packed row (:mod:`convex_nav._layout`) in the body
frame:

* ``support(cnt, row, bx, by) -> (vx, vy, feature, rho)``: the support point in the direction ``(bx, by)``
  (scaled so that its largest component is 1), the boundary feature it lies on and the radius of curvature
  there (0 at a corner or vertex, inf where flat);
* ``gradient(cnt, row, bx, by, k) -> (gx, gy)``: the gradient of constraint ``k`` at the point ``b``;
* ``constraints(cnt, row, bx, by, out)``: every constraint's value at ``b`` (``<= 0`` inside);
* ``multipliers(cnt, row, c, s, bx, by, feature, edge, tx, ty, out)``: multipliers of the active constraints
  at a support point, with ``sum_k lambda_k R grad_k = (tx, ty)`` (stationarity; ``out`` zeroed first by the
  caller).

:mod:`convex_nav._kernels` dispatches on the kind code (``KIND`` of each module) in three places
(``support_body``, ``_constraints``, ``_multipliers``; a kind's ``multipliers`` calls its own ``gradient``);
the pair classes of the narrow phase (polygon-polygon, convex-convex, mixed) are its own. Adding a kind: a
module here with the four kernels and its ``KIND``, its row layout in :mod:`convex_nav._layout`, its
:class:`convex_nav.geometry.Shape` subclass (``_pack`` and the Python reference of the same quantities),
one branch in each of the three dispatchers, and its tests. The kernels are inlined into the dispatchers
(numba's ``inline="always"``), so the split costs no call.
"""
