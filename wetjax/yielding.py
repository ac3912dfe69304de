"""Yield detection and yield thresholds of piles (thesis chapter 2).

A pile *yields* when its centre of mass runs away downhill: a mobile-disk centre of mass that has
moved more than ``runaway`` (default half a diameter) along x by the end of the run. For wet
piles a second criterion is checked alongside: the bridges between the floor and the deepest
layer (a wet pile fails there, eq. 2.6). Thresholds are found by batched bisection: every
iteration evaluates several interior points of the bracket as one vmapped program.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .parameters import Params
from .particles import Particles
from .runner import initial_states, run
from .scene import Scene


class YieldResult(NamedTuple):
    yielded: np.ndarray  # (B,) bool: centre-of-mass runaway
    displacement: np.ndarray  # (B,) downhill displacement of the centre of mass
    floor_bridges_start: np.ndarray  # (B,) bridges between the floor and mobile disks
    floor_bridges_end: np.ndarray


def floor_bridge_count(state) -> np.ndarray:
    """Bridges between immobilized and mobile disks, per replica (batched state)."""
    mobile = np.asarray(state.mobile)
    idx = np.asarray(state.neighbors.idx)
    mask = np.asarray(state.bridges)
    out = []
    for b in range(mask.shape[0]):
        n = mobile.shape[1]
        j = np.where(idx[b] < n, idx[b], 0)
        floor_i = ~mobile[b][:, None]
        mobile_j = mobile[b][j]
        out.append(int(np.sum(mask[b] & floor_i & mobile_j)))
    return np.asarray(out)


def yields(scene: Scene, particles, params: Params, t_end: float, *,
           runaway: float = 0.5, record_every: int | None = None) -> YieldResult:
    """Run a batch (params may hold 1-D arrays; particles one configuration or one per replica)
    for ~t_end and report which replicas yielded."""
    scene = scene.with_(record=("center_of_mass",))
    dt = float(np.max(np.asarray(params.dt)))
    steps = max(1, int(round(t_end / dt)))
    every = record_every or steps
    steps = (steps // every) * every
    states = initial_states(scene, particles, params,
                            batch_size=params.batch_size() or 1)
    start_bridges = floor_bridge_count(states) if scene.wet else None
    com0 = _com(states)
    res = run(scene, states, params, steps, record_every=every, chunk_steps=max(every, 5000))
    com = res["center_of_mass"][:, -1, 0]
    disp = com - com0
    end_bridges = floor_bridge_count(res.state) if scene.wet else None
    zeros = np.zeros_like(disp, dtype=int)
    return YieldResult(disp > runaway, disp,
                       start_bridges if start_bridges is not None else zeros,
                       end_bridges if end_bridges is not None else zeros)


def _com(states) -> np.ndarray:
    pos = np.asarray(states.position)[..., 0]
    w = np.asarray(states.mass) * np.asarray(states.mobile)
    return np.sum(w * pos, axis=-1) / np.sum(w, axis=-1)


class Threshold(NamedTuple):
    value: float  # midpoint of the final bracket
    low: float  # largest value that held
    high: float  # smallest value that yielded
    runs: int  # number of simulations used
    history: list


def _shrink(low, high, values, yielded):
    held = values[~yielded]
    failed = values[yielded]
    new_low = max([low] + [v for v in held if not failed.size or v < failed.min()])
    new_high = min([high] + [v for v in failed if v > new_low])
    return float(new_low), float(new_high)


def bisect_thresholds(scene: Scene, particles, params: Params, name: str, low, high, *,
                      t_end: float, tolerance: float = 0.01, points: int = 3,
                      runaway: float = 0.5) -> list[Threshold]:
    """Several threshold searches at once (S searches: ``params`` fields may be 1-D arrays of
    length S, ``particles`` one configuration or S of them, ``low``/``high`` scalars or length S).
    Every iteration runs S x points simulations as one vmapped program; each search's bracket
    shrinks by a factor points + 1 per iteration until its relative width is below
    ``tolerance``."""
    size = params.batch_size() or 1
    seq = [particles] * size if isinstance(particles, Particles) else list(particles)
    if len(seq) != size:
        size = len(seq)
    low = np.broadcast_to(np.asarray(low, float), (size,)).copy()
    high = np.broadcast_to(np.asarray(high, float), (size,)).copy()
    runs = np.zeros(size, int)
    history = [[] for _ in range(size)]
    active = np.ones(size, bool)

    def field(v, k):
        return float(np.asarray(v)[k]) if np.ndim(v) == 1 else float(v)

    while True:
        active &= (high - low) > tolerance * 0.5 * (high + low)
        todo = np.flatnonzero(active)
        if not todo.size:
            break
        values = np.stack([np.linspace(low[k], high[k], points + 2)[1:-1] for k in todo])
        fields = {f: np.repeat([field(getattr(params, f), k) for k in todo], points)
                  for f in params._fields}
        fields[name] = values.reshape(-1)
        batch = Params(**fields)
        configs = [seq[k] for k in todo for _ in range(points)]
        res = yields(scene, configs, batch, t_end, runaway=runaway)
        yielded = res.yielded.reshape(len(todo), points)
        for row, k in enumerate(todo):
            runs[k] += points
            history[k].append({"values": values[row].tolist(),
                               "yielded": yielded[row].tolist(),
                               "displacement": res.displacement.reshape(len(todo), points)[
                                   row].tolist()})
            new = _shrink(low[k], high[k], values[row], yielded[row])
            if new == (low[k], high[k]):  # non-monotone outcome: stop this search
                active[k] = False
            low[k], high[k] = new
    return [Threshold(0.5 * (low[k] + high[k]), float(low[k]), float(high[k]), int(runs[k]),
                      history[k]) for k in range(size)]


def bisect_threshold(scene: Scene, particles: Particles, params: Params, name: str,
                     low: float, high: float, **kwargs) -> Threshold:
    """One threshold search; see :func:`bisect_thresholds`."""
    return bisect_thresholds(scene, particles, params, name, low, high, **kwargs)[0]


def normalized(gravity_c: float, mass: float, tilt: float, theta_c: float) -> float:
    """m g_c sin(theta - theta_c) / sin(2 theta_c) (eq. 2.7)."""
    return mass * gravity_c * math.sin(tilt - theta_c) / math.sin(2.0 * theta_c)


class GradientThreshold(NamedTuple):
    value: float  # the parameter value where the runaway criterion is met
    runs: int  # forward+reverse simulations used
    history: list  # (value, displacement, derivative) per iteration
    sensitivities: dict  # d(threshold)/d(other parameter) by implicit differentiation


def gradient_threshold(scene: Scene, particles: Particles, params: Params, name: str,
                       guess: float, *, t_end: float, runaway: float = 0.5,
                       tolerance: float = 0.01, max_iterations: int = 12,
                       sensitivity_to: tuple[str, ...] = (), record_every: int = 500,
                       bracket: tuple[float, float] | None = None) -> GradientThreshold:
    """Threshold of ``name`` by Newton's method on the smooth criterion
    ``D(x) = downhill centre-of-mass displacement at t_end = runaway`` (the same criterion as the
    bisection). ``scene`` should use the smoothed bridge (``bridges="minimal_smooth"``) so that D
    is differentiable; derivatives come from ``jax.grad`` through :func:`wetjax.simulate`.
    Safeguarded Newton: once values on both sides are known (or ``bracket`` is given) a Newton
    step that leaves the bracket is replaced by bisection; before that, steps are limited to a
    factor 2. Stops when a step (or the bracket) is below ``tolerance`` relative.

    Caveat (measured): with the alpha = 0.5 spring the tangent dynamics blows up at contact
    onset, where dF/d(delta) diverges, so gradients through runs that make new contacts are
    useless; Hertz (alpha = 1.5) contacts give finite gradients.

    ``sensitivity_to`` names further parameters p; their threshold derivatives follow from the
    implicit function theorem on D(x*, p) = runaway: ``dx*/dp = -(dD/dp) / (dD/dx)``.
    """
    import jax
    import jax.numpy as jnp

    from .runner import initial_state, simulate

    dt = float(params.dt)
    steps = max(record_every, int(round(t_end / dt / record_every)) * record_every)
    probe = params.replace(**{name: 2.0 * guess})
    state = initial_state(scene.with_(record=()), particles, probe,
                          max_rupture_separation=float(params.rupture_separation) * 2.0)
    pos0 = np.asarray(state.position)[:, 0]
    w = np.asarray(state.mass) * np.asarray(state.mobile)
    com0 = float(np.sum(w * pos0) / np.sum(w))
    rec_scene = scene.with_(record=("center_of_mass",))
    names = (name,) + tuple(sensitivity_to)

    def displacement(values):
        p = params.replace(**dict(zip(names, values, strict=True)))
        _, records = simulate(rec_scene, state, p, steps, record_every)
        return records["center_of_mass"][-1, 0] - com0

    value_and_grad = jax.jit(jax.value_and_grad(displacement))
    others = [float(getattr(params, n)) for n in sensitivity_to]
    lo, hi = (-math.inf, math.inf) if bracket is None else bracket
    x = float(guess)
    history = []
    for _ in range(max_iterations):
        d, grad = value_and_grad(jnp.asarray([x] + others))
        d, grad = float(d), np.asarray(grad)
        history.append((x, d, float(grad[0])))
        if d < runaway:
            lo = max(lo, x)
        else:
            hi = min(hi, x)
        slope = grad[0]
        newton = x - (d - runaway) / slope if np.isfinite(slope) and slope > 0 else math.nan
        if np.isfinite(lo) and np.isfinite(hi):
            # safeguarded Newton: bisect whenever the Newton step leaves the bracket
            nxt = newton if lo < newton < hi else 0.5 * (lo + hi)
        elif np.isfinite(newton):
            nxt = float(np.clip(newton, 0.5 * x, 2.0 * x))
        else:
            nxt = 2.0 * x if d < runaway else 0.5 * x
        done = abs(nxt - x) < tolerance * abs(x) or (
            np.isfinite(lo) and np.isfinite(hi) and hi - lo < tolerance * abs(x))
        x = float(nxt)
        if done:
            break
    d, grad = value_and_grad(jnp.asarray([x] + others))
    history.append((x, float(d), float(np.asarray(grad)[0])))
    grad = np.asarray(grad)
    sens = {n: float(-grad[1 + k] / grad[0]) for k, n in enumerate(sensitivity_to)}
    return GradientThreshold(x, len(history), history, sens)
