"""B independent worlds of one scenario stepped together on arrays, with the shield inside.

``convex_nav.vector_env(scenario, num_envs=B, shield=None, shield_options=None, **options)`` returns a
:class:`ConvexNavVectorEnv`: B copies ("worlds") of :class:`convex_nav.env.ConvexNavEnv` with the same
scenario and options, stepped in one call. The batch is the unit: arrays in, arrays out, with a world axis
and an agent axis (VMAS's layout; Gymnasium's vector conventions otherwise).

Spaces
    ``single_observation_space`` / ``single_action_space`` are one agent's (those of the ParallelEnv);
    ``observation_space`` is ``Box(B, n, obs_dim)`` and ``action_space`` ``Box(B, n, M)``.

``reset(seed=None, options=None) -> (obs, infos)``
    ``obs`` (B, n, obs_dim) float32. ``seed``: an int ``s`` resets world ``w`` with seed ``s + w``
    (Gymnasium's vector convention), a sequence gives one seed (or None) per world, None lets every world
    continue its own generator (fresh entropy on the first reset).

``step(actions) -> (obs, rewards, terminated, truncated, infos)``
    ``actions`` (B, n, M), normalised as the ParallelEnv's (finite values are clipped to [-1, 1]; NaN/inf,
    a wrong shape or dtype raise ``ValueError`` naming the world and agent, before anything changes);
    ``rewards`` (B, n) float64; ``terminated``, ``truncated`` (B,) bool (episodes end for all agents of a
    world together).

Automatic reset (Gymnasium's same-step mode, as SB3 expects): a world whose episode ended on this step is
reset at once from its own generator (as ``env.reset()`` without a seed); the returned ``obs`` of that world
is the first of its next episode and ``infos["final_obs"]`` (B, n, obs_dim) holds the last one, valid where
``infos["_final_obs"]`` (B,) is True (``infos["final_poses"]`` (B, n, 3): the poses of that last step).

Infos (arrays, one entry per world and agent; they describe the step just taken, for an ended world its
final step -- SB3's convention; Gymnasium's same-step mode would put the reset infos there): ``cost`` (B, n) (1.0 while in contact), ``collisions`` (B, n) (events so far in the episode),
``at_goal`` (B, n), and with a shield ``shield_correction`` (B, n), ``shield_intervened`` (B, n),
``shield_h_min`` (B, n), ``shield_fallback`` (B,), ``shield_status`` (B,) and the inputs
``shield_u_nominal``, ``shield_u_safe`` (B, n, M), with the meaning of the wrappers' keys
(:mod:`shields.wrapper`); reset infos have the same keys with neutral values (status ``"reset"``).

The shield
    ``shield="ncbf"`` or ``"circle"`` filters every world's joint action through the filter of
    :class:`shields.NCBFShield` / :class:`shields.CircleCBFShield` (options: ``shield_options``, the
    wrappers' keyword arguments), all worlds in one :class:`shields.batch.FilterBatch` call; ``"none"``
    passes actions through with the same info keys (``NoShield``); ``None`` adds no shield keys. This
    module never imports :mod:`shields`: a name is looked up among the entry points of
    :data:`SHIELD_GROUP` (:mod:`shields.vector` declares these three), and ``shield`` may also be a factory
    ``(env, num_envs, options)`` returning an object with :class:`shields.vector.VectorShield`'s methods.

Equivalence with the ParallelEnv (the reference): world ``w`` of an env reset with seed ``s`` follows bit for
bit ``ConvexNavEnv(scenario, **options)`` reset with seed ``s + w`` (wrapped in the shield of the same name
and options), stepped with the joint actions ``actions[w]`` and reset without a seed when its episode ends
-- observations, rewards, flags, infos and the shield's safe inputs.

What is batched: the nominal inputs, the shield (one compiled call for the default formulation's rows of all
worlds, then each world's QP stages), the dynamics (one call per model over all worlds) and, in ONE compiled
call (:func:`_step_worlds`), every world's distances, collisions, rewards and observations through the
ParallelEnv's own kernels (:func:`convex_nav.env.world_geometry`, ``outcome_kernel``, ``observe_kernel``).
Resets run the ParallelEnv's own ``reset`` on the world's copy, whose state is then adopted (worlds may
differ in their number of obstacles: per-body and per-pair arrays are stored end to end).

``render()`` draws one world (``render_mode="rgb_array"``); :meth:`ConvexNavVectorEnv.world` is a snapshot
of one world for external checks.
"""

from __future__ import annotations

import copy
import importlib.metadata
import numbers
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from convex_nav._jit import entry, njit, use_compiled
from convex_nav.env import ConvexNavEnv, World, observe_kernel, outcome_kernel, recorded_reset, world_geometry
from convex_nav.scenarios import Scenario

Array = NDArray[np.float64]

__all__ = ["ConvexNavVectorEnv", "vector_env"]

# the per-agent arrays of ConvexNavEnv.state_arrays("agents"), kept here as (B, n, ...) arrays self._<name>
_AGENT_NAMES = tuple(k for k, _, _ in ConvexNavEnv.STATE_FIELDS["agents"])
_PAIR_NAMES = tuple(k for k, _, _ in ConvexNavEnv.STATE_FIELDS["pairs"])


class _EndToEnd:
    """Arrays of one kind (per body, per pair, ...) of every world stored end to end along axis 0: world w's
    part of each is ``[ptr[w]:ptr[w + 1]]``."""

    def __init__(self, parts: list[dict[str, NDArray[Any]]]):
        self.names = tuple(parts[0])
        self.arrays = {k: np.ascontiguousarray(np.concatenate([p[k] for p in parts])) for k in self.names}
        sizes = [len(p[self.names[0]]) for p in parts]
        self.ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    def part(self, w: int) -> dict[str, NDArray[Any]]:
        lo, hi = self.ptr[w], self.ptr[w + 1]
        return {k: a[lo:hi] for k, a in self.arrays.items()}

    def put(self, w: int, values: dict[str, NDArray[Any]]) -> _EndToEnd:
        """World w's part replaced by ``values``: in place when its length is unchanged, else a new store."""
        if len(values[self.names[0]]) == self.ptr[w + 1] - self.ptr[w]:
            for k, v in self.part(w).items():
                v[...] = values[k]
            return self
        parts = [values if v == w else {k: a.copy() for k, a in self.part(v).items()} for v in range(len(self.ptr) - 1)]
        return _EndToEnd(parts)


def _parts(env: ConvexNavEnv) -> dict[str, dict[str, NDArray[Any]]]:
    """One world's state by kind, read from its ParallelEnv after a reset."""
    return {kind: env.state_arrays(kind) for kind in ("bodies", "pairs", "obstacles")}


class ConvexNavVectorEnv:
    """B worlds of one scenario stepped together, the shield inside (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "name": "convex_nav_vector_v0",
                                          "render_fps": 10, "autoreset_mode": "same_step"}

    def __init__(self, scenario: str | Scenario = "paper_convex", num_envs: int = 1, shield: str | None = None,
                 shield_options: dict[str, Any] | None = None, render_mode: str | None = None, **options: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise ValueError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        first = ConvexNavEnv(scenario, render_mode=render_mode, **options)
        B = int(num_envs)
        self.worlds = [first] + [ConvexNavEnv(first.scenario, render_mode=render_mode, config=first.config)
                                 for _ in range(B - 1)]
        """Each world's ParallelEnv: resets run on it; its state is the batch's after :meth:`world` / :meth:`render`."""
        self.num_envs = B
        self.scenario = first.scenario
        self.config = first.config
        self.render_mode = render_mode
        self.possible_agents = list(first.possible_agents)
        self.num_agents = len(self.possible_agents)
        self.action_dim = first.action_dim
        agent = self.possible_agents[0]
        self.single_observation_space = first.observation_space(agent)
        self.single_action_space = first.action_space(agent)
        so, sa = self.single_observation_space, self.single_action_space
        rep = (B, self.num_agents, 1)
        self.observation_space = spaces.Box(np.tile(so.low, rep), np.tile(so.high, rep), dtype=np.float32)
        self.action_space = spaces.Box(np.tile(sa.low, rep), np.tile(sa.high, rep), dtype=np.float32)
        self._obs_dim = int(so.shape[0])
        const = first.step_constants()
        self._params, self._radii, self._k_agents = const["params"], const["radii"], const["k_agents"]
        self.shield = shield
        opts = dict(shield_options or {})
        self._shield: Any = make_vector_shield(shield, first, B, opts)
        self.shield_options = opts
        self._reset_done = False
        self._starts: list[dict[str, Any] | None] = [None] * B
        self._episode_actions: list[list[NDArray[np.float64]]] = [[] for _ in range(B)]

    # --- reset -----------------------------------------------------------------------------------------
    def _seeds(self, seed: Any) -> list[int | None]:
        B = self.num_envs
        if seed is None:
            return [None] * B
        if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
            return [int(seed) + w for w in range(B)]
        if isinstance(seed, Sequence) and not isinstance(seed, str) and len(seed) == B and all(
                s is None or (isinstance(s, numbers.Integral) and not isinstance(s, bool)) for s in seed):
            return [None if s is None else int(s) for s in seed]
        raise ValueError(f"seed: expected None, an int or a sequence of {B} ints (or None), got {seed!r}")

    def reset(self, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        seeds = self._seeds(seed)
        B, n = self.num_envs, self.num_agents
        obs = np.empty((B, n, self._obs_dim), dtype=np.float32)
        for w in range(B):
            obs[w] = self._reset_world(w, seeds[w], options)
        parts = [_parts(env) for env in self.worlds]
        self._store = {k: _EndToEnd([p[k] for p in parts]) for k in parts[0]}
        agents = [env.state_arrays("agents") for env in self.worlds]
        for k in _AGENT_NAMES:
            setattr(self, "_" + k, np.stack([a[k] for a in agents]))
        consts = [env.step_constants() for env in self.worlds]
        self._ko = np.array([c["ko"] for c in consts], dtype=np.int64)
        self._ka = consts[0]["ka"]
        self._cycles = np.zeros(B, dtype=np.int64)
        if self._shield is not None:
            self._shield.reset(self.worlds)
        self._reset_done = True
        infos: dict[str, Any] = {"cost": np.zeros((B, n)), "collisions": np.zeros((B, n), dtype=np.int64),
                                 "at_goal": self._at_goal.copy()}
        if self._shield is not None:
            zero = np.zeros((B, n, self.action_dim))
            infos.update(self._shield.infos(zero, zero, None, "reset"))
        return obs, infos

    def _reset_world(self, w: int, seed: int | None, options: dict[str, Any] | None,
                     start: dict[str, Any] | None = None) -> NDArray[np.float32]:
        """Reset world w's ParallelEnv and record how (``start``: redo a recorded start instead): the seed,
        or the state of the world's generator that an unseeded reset draws its layout from."""
        o, _, self._starts[w] = recorded_reset(self.worlds[w], seed, options, start)
        self._episode_actions[w] = []
        return np.stack([o[a] for a in self.possible_agents])

    def _adopt(self, w: int, replayed: bool = False) -> None:
        """World w's state from its ParallelEnv: after its reset (its filter reset or rebuilt), or after a
        replay (``replayed``: the filter, which the replay stepped, is kept)."""
        env = self.worlds[w]
        for k, part in _parts(env).items():
            self._store[k] = self._store[k].put(w, part)
        agents = env.state_arrays("agents")
        for k in _AGENT_NAMES:
            getattr(self, "_" + k)[w] = agents[k]
        self._ko[w] = env.step_constants()["ko"]
        self._cycles[w] = env.cycles if replayed else 0
        if self._shield is not None and not replayed:
            self._shield.reset_world(w, env)

    # --- step ------------------------------------------------------------------------------------------
    def _read_actions(self, actions: Any) -> Array:
        B, n, M = self.num_envs, self.num_agents, self.action_dim
        try:
            A = np.asarray(actions)
        except (TypeError, ValueError):
            raise ValueError(f"actions: expected an array of shape ({B}, {n}, {M}), "
                             f"got {type(actions).__name__}") from None
        if A.shape != (B, n, M):
            raise ValueError(f"actions: expected shape ({B}, {n}, {M}) (worlds, agents, action), got {A.shape}")
        if A.dtype.kind not in "fiu":
            raise ValueError(f"actions: expected a float array, got dtype {A.dtype}")
        A = np.array(A, dtype=np.float64)
        ok = np.isfinite(A).all(axis=2)
        if not ok.all():
            w, i = np.argwhere(~ok)[0]
            raise ValueError(f"actions[{w}, {i}] (world {w}, agent {self.possible_agents[i]!r}): contains NaN or inf")
        return A

    def step(self, actions: Any) -> tuple[NDArray[np.float32], Array, NDArray[np.bool_], NDArray[np.bool_],
                                          dict[str, Any]]:
        if not self._reset_done:
            raise RuntimeError("step: the environment has not been reset: call reset() first")
        A = self._read_actions(actions)
        A_nominal = A.copy()  # (recorded per world for checkpoints: the replay feeds them again)
        ref = self.worlds[0]  # the action <-> input maps and the integration are the same for every world
        cfg = self.config
        shield = self._shield
        if shield is not None:
            U = ref.actions_to_inputs(A)
            Us, rep = shield.certify(self._poses, U, self._goals, self._at_goal)
        if shield is not None and shield.filtering:  # the safe inputs held exactly (a copy: the infos keep Us)
            a, _, new = ref.integrate_inputs(self._poses, np.array(Us, dtype=np.float64))
        else:
            a, _, new = ref.integrate(self._poses, A)
        self._last_action[...] = a
        B, n = self.num_envs, self.num_agents
        reward = np.empty((B, n))
        cost = np.empty((B, n))
        any_event = np.zeros(B, dtype=np.bool_)
        obs = np.empty((B, n, self._obs_dim), dtype=np.float32)
        st = self._store
        bo, ob = st["bodies"], st["obstacles"]
        start = 0
        while True:
            pa = st["pairs"]
            start = _step_worlds(
                start, new,
                (self._poses, self._goals, self._goal_headings, self._goal_dist, self._reached, self._collisions,
                 self._at_goal, self._last_action, self._radii),
                tuple(bo.arrays[k] for k in ("all_poses", "kinds", "counts", "rows", "radii_all")) + (bo.ptr,),
                tuple(pa.arrays[k] for k in _PAIR_NAMES) + (pa.ptr,),
                (ob.arrays["vertices"], ob.arrays["nv"], ob.ptr, self._ko),
                self._params, self._k_agents, self._ka, reward, cost, any_event, obs,
            )
            if start < 0:
                break
            self._grow_near(start)  # world `start` has more near pairs than its buffers hold: on from there
        self._cycles += 1
        terminated = self._at_goal.all(axis=1)
        if cfg.terminate_on_collision:
            terminated |= any_event
        truncated = ~terminated & (self._cycles >= cfg.max_cycles)
        infos: dict[str, Any] = {"cost": cost, "collisions": self._collisions.copy(), "at_goal": self._at_goal.copy()}
        if shield is not None:
            infos.update(shield.infos(U, Us, rep, "none"))
        done = terminated | truncated
        infos["final_obs"] = obs.copy()
        infos["_final_obs"] = done
        infos["final_poses"] = self._poses.copy()  # (the last poses of the worlds that reset below)
        for w in range(B):
            self._episode_actions[w].append(A_nominal[w])
        for w in np.flatnonzero(done):
            obs[w] = self._reset_world(int(w), None, None)
            self._adopt(int(w))
        return obs, reward, terminated, truncated, infos

    def _grow_near(self, w: int) -> None:
        """Double world w's near-list buffers (its previous step's list kept), as the ParallelEnv does."""
        env = self.worlds[w]
        part = self._store["pairs"].part(w)
        env.load_state_arrays({"pairs": part})
        env.grow_near(2 * len(part["near"]))
        self._store["pairs"] = self._store["pairs"].put(w, env.state_arrays("pairs"))

    # --- checkpoints: JSON and arrays, replayed (no pickles) -------------------------------------------
    def state_dict(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        """The worlds' state as (a JSON-able dict, arrays): per world how its episode began (seed or generator
        state) and the actions since. :meth:`load_state_dict` replays them (every step of the batch is world
        by world the ParallelEnv's, so the replayed state is the saved one bit for bit)."""
        if not self._reset_done:
            raise RuntimeError("state_dict: reset() the environment first")
        meta = {"num_envs": self.num_envs, "agents": list(self.possible_agents), "starts": copy.deepcopy(self._starts)}
        arrays = {f"actions_{w}": (np.stack(a) if a else np.zeros((0, self.num_agents, self.action_dim)))
                  for w, a in enumerate(self._episode_actions)}
        return meta, arrays

    def load_state_dict(self, meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> NDArray[np.float32]:
        """Rebuild :meth:`state_dict`'s state by replaying every world's episode (on its ParallelEnv, through
        the shield's wrapper with the batch's own filter for that world); returns the observations."""
        B, n = self.num_envs, self.num_agents
        if int(meta["num_envs"]) != B or list(meta["agents"]) != self.possible_agents:
            raise ValueError(f"state: saved for {meta['num_envs']} worlds of {meta['agents']}, this env has {B} of "
                             f"{self.possible_agents}")
        self.reset(seed=[0] * B)  # the batch's arrays and filters exist; every world is replayed below
        obs = np.empty((B, n, self._obs_dim), dtype=np.float32)
        for w in range(B):
            obs[w] = self._reset_world(w, None, None, start=meta["starts"][w])
            self._adopt(w)
            env = self.worlds[w]
            stepper: Any = env if self._shield is None else self._shield.replayer(w, env)
            for A in np.asarray(arrays[f"actions_{w}"], dtype=np.float64):
                o, *_ = stepper.step(dict(zip(self.possible_agents, A)))
                self._episode_actions[w].append(A.copy())
                obs[w] = np.stack([o[a] for a in self.possible_agents])
            if not env.agents and len(self._episode_actions[w]):
                raise ValueError(f"state: world {w}'s replayed episode ended; the saved actions do not match its start")
            self._adopt(w, replayed=True)
            if self._shield is not None:
                self._shield.adopt_replay(w, env, stepper)
        return obs

    # --- one world -------------------------------------------------------------------------------------
    def _sync(self, w: int) -> ConvexNavEnv:
        """World w's ParallelEnv with the batch's state written into it."""
        if not self._reset_done:
            raise RuntimeError("the environment has not been reset: call reset() first")
        env = self.worlds[w]
        env.load_state_arrays({"agents": {k: getattr(self, "_" + k)[w] for k in _AGENT_NAMES},
                               "bodies": self._store["bodies"].part(w), "pairs": self._store["pairs"].part(w)},
                              cycles=int(self._cycles[w]))
        return env

    def world(self, w: int = 0) -> World:
        """A snapshot of world ``w`` (:class:`convex_nav.env.World`: shapes, poses, dynamics, obstacles, ...)."""
        return self._sync(self._world_index(w)).world

    def _world_index(self, w: Any) -> int:
        if isinstance(w, bool) or not isinstance(w, numbers.Integral) or not 0 <= w < self.num_envs:
            raise ValueError(f"world: an index in [0, {self.num_envs}), got {w!r}")
        return int(w)

    @property
    def cycles(self) -> NDArray[np.int64]:
        """(B,) steps every world's current episode has taken (read-only view)."""
        v = self._cycles.view()
        v.flags.writeable = False
        return v

    @property
    def poses(self) -> NDArray[np.float64]:
        """(B, n, 3) every world's poses now (read-only view)."""
        v = self._poses.view()
        v.flags.writeable = False
        return v

    @property
    def goals(self) -> NDArray[np.float64]:
        """(B, n, 2) every world's goals of its current episode (read-only view)."""
        v = self._goals.view()
        v.flags.writeable = False
        return v

    @property
    def at_goal(self) -> NDArray[np.bool_]:
        """(B, n) which agents of every world are at their goal now (read-only view)."""
        v = self._at_goal.view()
        v.flags.writeable = False
        return v

    def reset_worlds(self, worlds: Sequence[int]) -> NDArray[np.float32]:
        """Reset the given worlds alone, each from its own generator (as a finished world is reset inside
        :meth:`step`); the other worlds keep their episodes. Returns their first observations (k, n, obs_dim)."""
        if not self._reset_done:
            raise RuntimeError("reset_worlds: the environment has not been reset: call reset() first")
        idx = [self._world_index(w) for w in worlds]
        out = np.empty((len(idx), self.num_agents, self._obs_dim), dtype=np.float32)
        for k, w in enumerate(idx):
            out[k] = self._reset_world(w, None, None)
            self._adopt(w)
        return out

    @property
    def filters(self) -> Any:
        """The shield's filters (:class:`shields.batch.FilterBatch` for the package's shields; None without a
        filtering shield or before reset)."""
        return None if self._shield is None else self._shield.filters

    def render(self, world: int = 0) -> NDArray[np.uint8] | None:
        """An (H, W, 3) frame of world ``world`` (``render_mode="rgb_array"``)."""
        return self._sync(self._world_index(world)).render()

    def close(self) -> None:
        for env in self.worlds:
            env.close()


SHIELD_GROUP = "convex_nav.vector_shields"
"""Entry-point group of the shields a vector env finds by name: each entry is a factory
``(env, num_envs, options) -> shield`` (this package's ``ncbf``, ``circle`` and ``none`` are
:mod:`shields.vector`'s, declared in its ``pyproject.toml``)."""


def registered_shields() -> dict[str, Any]:
    """The shield names of :data:`SHIELD_GROUP` -> their (not yet loaded) entry points."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=SHIELD_GROUP)}


def make_vector_shield(shield: Any, env: ConvexNavEnv, num_envs: int, options: dict[str, Any]) -> Any:
    """The shield object of a vector env of ``num_envs`` worlds like ``env``: None for ``shield=None``, a
    registered name's factory (:data:`SHIELD_GROUP`) or ``shield`` itself if it is a factory, called with
    ``(env, num_envs, options)``. ``ValueError`` naming the argument otherwise."""
    if shield is None:
        if options:
            raise ValueError(f"shield_options: given without a shield (shield=None), got {sorted(options)}")
        return None
    if isinstance(shield, str):
        entries = registered_shields()
        if shield not in entries:
            hint = "" if entries else (f" (no shield is registered under the entry-point group {SHIELD_GROUP!r}: "
                                       "install the package, e.g. pip install -e .)")
            raise ValueError(f"shield: unknown shield {shield!r}; valid: None, "
                             f"{', '.join(map(repr, sorted(entries)))}{hint}")
        return entries[shield].load()(env, num_envs, options)
    if callable(shield):
        return shield(env, num_envs, options)
    raise ValueError(f"shield: expected None, a registered name or a factory (env, num_envs, options), got {shield!r}")


def vector_env(scenario: str | Scenario = "paper_convex", num_envs: int = 1, shield: str | None = None,
               shield_options: dict[str, Any] | None = None, render_mode: str | None = None,
               **options: Any) -> ConvexNavVectorEnv:
    """``num_envs`` worlds of ``scenario`` stepped together (see :class:`ConvexNavVectorEnv`)."""
    return ConvexNavVectorEnv(scenario, num_envs, shield=shield, shield_options=shield_options,
                              render_mode=render_mode, **options)


# ================================================================================================
# the compiled step of every world: the ParallelEnv's kernels on each world's part of the batch
# ================================================================================================


@njit(cache=True)
def world_bodies(poses, body_ptr, X, w):  # type: ignore[no-untyped-def]
    """World w's part of bodies stored end to end (``poses[body_ptr[w]:body_ptr[w + 1]]``, agents first), its
    agents' poses set to ``X[w]``."""
    P = poses[body_ptr[w]: body_ptr[w + 1]]
    for i in range(X.shape[1]):
        for c in range(3):
            P[i, c] = X[w, i, c]
    return P


@entry
def _step_worlds(start, new, agents, bodies, pairs, obstacles, params, k_agents, ka, reward, cost, any_event,
                 obs):  # type: ignore[no-untyped-def]
    """For every world w >= ``start`` at its integrated poses ``new[w]``: the distances (:func:`world_geometry`),
    the outcome (contacts, collision events, goals, rewards) and the observations, exactly as
    ``ConvexNavEnv.step`` does for one world. State arrays are updated in place. Returns -1, or the first world
    whose near list does not fit its buffers (that world and the later ones are untouched: grow them, call
    again from there)."""
    poses, goals, goal_headings, goal_dist, reached, collisions, at_goal, last_action, radii = agents
    all_poses, kinds, counts, rows, radii_all, body_ptr = bodies
    (near, ni, nj, dist, direction, warm, intersecting, was_contact, prev_near, prev_warm, prev_intersecting,
     pair_ptr) = pairs
    obs_vertices, obs_nv, obs_ptr, ko = obstacles
    obs_range = params[0]
    B = new.shape[0]
    n = new.shape[1]
    for w in range(start, B):
        b0 = body_ptr[w]
        b1 = body_ptr[w + 1]
        P = world_bodies(all_poses, body_ptr, new, w)
        q0 = pair_ptr[w]
        q1 = pair_ptr[w + 1]
        o0 = obs_ptr[w]
        o1 = obs_ptr[w + 1]
        wnear = near[q0:q1]
        wni = ni[q0:q1]
        wnj = nj[q0:q1]
        wdist = dist[q0:q1]
        wdir = direction[q0:q1]
        inter = intersecting[q0:q1]
        was = was_contact[q0:q1]
        k = world_geometry(P, n, obs_range,
                            (radii, radii_all[b0:b1], obs_vertices[o0:o1], obs_nv[o0:o1], kinds[b0:b1], counts[b0:b1],
                             rows[b0:b1]),
                            (wnear, wni, wnj, wdist, wdir, warm[q0:q1], inter, was, prev_near[q0:q1], prev_warm[q0:q1],
                             prev_intersecting[q0:q1]))
        if k < 0:
            return w
        poses[w] = new[w]
        any_event[w] = outcome_kernel(wni, wnj, n, wnear, inter, was, collisions[w], new[w], goals[w], goal_headings[w],
                                       goal_dist[w], reached[w], last_action[w], params[1], params[2], params[3],
                                       params[4], params[5], params[6], reward[w], cost[w], at_goal[w])
        observe_kernel(P, n, goals[w], params[7], at_goal[w], last_action[w], wnear, wni, wnj, wdist, wdir,
                        radii_all[b0:b1], ka, ko[w], k_agents, obs_range, params[8], params[9], obs[w])
    return -1


use_compiled(globals())
