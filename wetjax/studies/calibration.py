"""Calibration: model parameters fitted so that computed yield thresholds match measured ones.

The fit minimises half the sum of squared relative residuals r_k = (g_k(p) - target_k) /
target_k over parameters p (S_c, f_LB, ...), in log p (they are positive and the thresholds
scale roughly as powers of them). The gradient J^T r comes from the thresholds' implicit
derivatives (:func:`wetjax.studies.yielding.gradient_threshold`'s ``sensitivity_to``: the
implicit function theorem on the runaway criterion), and an optax optimizer turns it into a
step. The default optimizer is :func:`gauss_newton` chained with ``optax.scale(-1)``: with a
handful of thresholds, each a run of Newton iterations through the dynamics, a step that uses
the Jacobian (the residuals' curvature) converges in a few evaluations where a first-order
optimizer (``optax.adam``, also accepted) needs tens.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import optax

from ..errors import InvalidInputError
from ..model.parameters import Params
from ..model.particles import Particles
from ..model.scene import Scene


def gauss_newton(damping: float = 1e-9) -> optax.GradientTransformationExtraArgs:
    """An optax transformation that turns the gradient ``J^T r`` of 0.5 |r|^2 into the
    Gauss-Newton step ``(J^T J + mu I)^-1 J^T r`` (mu = ``damping`` times the trace of J^T J
    over the parameter count: Levenberg's regularisation, for directions the data do not
    constrain). The Jacobian (residuals x parameters, in the order of the flattened
    parameters) is the extra argument ``jacobian``. Chain it with ``optax.scale(-1.0)``."""

    def init(params):
        return optax.EmptyState()

    def update(updates, state, params=None, *, jacobian=None, **extra):
        if jacobian is None:
            raise InvalidInputError("gauss_newton needs the residuals' Jacobian: "
                                    "optimizer.update(grads, state, params, jacobian=J)")
        leaves, tree = _flatten(updates)
        j = np.asarray(jacobian, float)
        normal = j.T @ j
        mu = damping * max(np.trace(normal) / max(len(leaves), 1), 1e-300)
        step = np.linalg.solve(normal + mu * np.eye(len(leaves)), np.asarray(leaves, float))
        return _unflatten(tree, step), state

    return optax.GradientTransformationExtraArgs(init, update)


def _flatten(tree: dict):
    keys = sorted(tree)
    return [float(tree[k]) for k in keys], keys


def _unflatten(keys, values) -> dict:
    return {k: float(v) for k, v in zip(keys, values, strict=True)}


class Calibration(NamedTuple):
    """``values``: the fitted parameters; ``thresholds`` and ``residuals`` (relative) there;
    ``loss`` = 0.5 sum r^2; ``converged``: every |r_k| below the tolerance; ``history``: per
    evaluation the values, thresholds and loss; ``evaluations``: threshold sets computed;
    ``stopped``: why the fit ended ("converged", "max_evaluations", "no_sensitivity": no
    threshold depends on the parameters where the fit stands, e.g. every pile fails by a fold,
    or "no_descent": halved steps from the best point did not lower the loss)."""

    values: dict
    thresholds: np.ndarray
    residuals: np.ndarray
    loss: float
    converged: bool
    evaluations: int
    history: list
    stopped: str = "converged"


ThresholdsFn = Callable[[dict], tuple[np.ndarray, dict]]
"""``fn(values) -> (thresholds (K,), {parameter: d thresholds / d parameter (K,)})``."""


def fit_thresholds(thresholds: ThresholdsFn, targets: Sequence[float], start: dict, *,
                   optimizer: optax.GradientTransformation | None = None,
                   tolerance: float = 1e-3, max_evaluations: int = 20,
                   backtrack: bool | None = None, max_halvings: int = 4) -> Calibration:
    """Fit the parameters in ``start`` (positive floats, fitted in log space) so that
    ``thresholds(values)`` matches ``targets`` (relative least squares). ``optimizer``: any optax
    transformation of the gradient in log space (default: :func:`gauss_newton` then
    ``scale(-1)``); it receives ``jacobian=`` as an extra argument, which plain transformations
    ignore. Stops when every relative residual is below ``tolerance``.

    ``backtrack`` (default: on for the default optimizer, off for one passed in, whose own
    schedule may raise the loss on purpose): a step that does not lower the loss is halved
    from the best point so far, up to ``max_halvings`` times, and then the fit stops with
    ``stopped="no_descent"``. Thresholds of disordered piles are piecewise in S_c (rupture
    pieces and folds), and an undamped Gauss-Newton step across a jump can cycle (measured:
    S_c 0.0080 -> 0.0089 -> 0.0104 -> 0.0077 -> ... from 0.008, ``calibrate_rupture.py``).
    The result is always the best point evaluated."""
    targets = _checked_fit_input(targets, start, tolerance, max_evaluations, max_halvings)
    optimizer, backtrack = _chosen_optimizer(optimizer, backtrack)
    log_values = {k: math.log(float(v)) for k, v in start.items()}
    keys = sorted(log_values)
    state = optimizer.init(log_values)
    history = []
    best = None  # (loss, log values, values, thresholds, residuals) of the best point
    step, halvings, stopped = None, 0, "max_evaluations"
    for evaluation in range(1, max_evaluations + 1):
        values = {k: math.exp(v) for k, v in log_values.items()}
        g, derivatives, r, loss = _evaluated(thresholds, values, targets)
        history.append(dict(values=values, thresholds=g.tolist(), loss=loss))
        if backtrack and best is not None and not loss < best[0]:
            history[-1]["rejected"] = True
            if halvings == max_halvings:
                stopped = "no_descent"
                break
            halvings += 1
            step = {k: 0.5 * v for k, v in step.items()}
            log_values = {k: best[1][k] + step[k] for k in keys}
            continue
        best, halvings = (loss, log_values, values, g, r), 0
        if bool(np.all(np.abs(r) < tolerance)):
            stopped = "converged"
            break
        if evaluation == max_evaluations:
            break
        jac = _log_jacobian(derivatives, values, targets, keys)
        if not np.any(jac):
            # a zero gradient would repeat the same evaluation until max_evaluations
            stopped = "no_sensitivity"
            break
        step, state = _optimizer_step(optimizer, state, log_values, jac, r, keys)
        log_values = {k: log_values[k] + step[k] for k in keys}
    if not backtrack:  # the last point evaluated, as a plain optimizer loop ends
        best = (loss, log_values, values, g, r)
    loss, _, values, g, r = best
    converged = bool(np.all(np.abs(r) < tolerance))
    return Calibration(values, g, r, loss, converged, evaluation, history, stopped)


def _checked_fit_input(targets, start: dict, tolerance, max_evaluations, max_halvings
                       ) -> np.ndarray:
    """The targets as a float array; raises InvalidInputError for an input
    :func:`fit_thresholds` refuses."""
    targets = np.asarray(targets, float)
    if targets.ndim != 1 or not len(targets) or not np.all(np.isfinite(targets)) or np.any(
            targets <= 0):
        raise InvalidInputError("targets must be a non-empty list of finite thresholds > 0")
    if not start or any(not (isinstance(v, int | float) and math.isfinite(v) and v > 0)
                        for v in start.values()):
        raise InvalidInputError(f"start must map parameter names to positive numbers, got "
                                f"{start!r}")
    if not (tolerance > 0 and max_evaluations >= 1):
        raise InvalidInputError("tolerance must be > 0 and max_evaluations >= 1")
    if isinstance(max_halvings, bool) or not isinstance(max_halvings, int) or max_halvings < 0:
        raise InvalidInputError(f"max_halvings must be an integer >= 0, got {max_halvings!r}")
    return targets


def _chosen_optimizer(optimizer, backtrack):
    """(the optimizer, accepting ``jacobian=``: Gauss-Newton then scale(-1) by default,
    whether to backtrack: by default only for the default optimizer)."""
    if backtrack is None:
        backtrack = optimizer is None
    if optimizer is None:
        optimizer = optax.chain(gauss_newton(), optax.scale(-1.0))
    return optax.with_extra_args_support(optimizer), backtrack


def _evaluated(thresholds: ThresholdsFn, values: dict, targets: np.ndarray):
    """(thresholds g, their derivatives, relative residuals r, loss 0.5 r.r) at ``values``;
    raises InvalidInputError if ``thresholds`` returns the wrong shape."""
    g, derivatives = thresholds(values)
    g = np.asarray(g, float)
    if g.shape != targets.shape:
        raise InvalidInputError(f"thresholds returned shape {g.shape}, targets are "
                                f"{targets.shape}")
    r = (g - targets) / targets
    loss = 0.5 * float(r @ r)
    return g, derivatives, r, loss


def _log_jacobian(derivatives: dict, values: dict, targets: np.ndarray, keys) -> np.ndarray:
    """The Jacobian d r_k / d log p (residuals x parameters in the order of ``keys``); raises
    InvalidInputError if a derivative is not finite."""
    # d r_k / d log p = (d g_k / d p) p / target_k
    jac = np.stack([np.asarray(derivatives[k], float) * values[k] / targets for k in keys],
                   axis=1)
    if not np.all(np.isfinite(jac)):
        raise InvalidInputError(f"non-finite threshold derivatives at {values}: {jac}")
    return jac


def _optimizer_step(optimizer, state, log_values: dict, jac: np.ndarray, r: np.ndarray, keys):
    """(the optimizer's step in log space {parameter: float}, its new state) from the gradient
    J^T r."""
    grads = {k: float(jac[:, i] @ r) for i, k in enumerate(keys)}
    updates, state = optimizer.update(grads, state, log_values, jacobian=jac)
    return {k: float(updates[k]) for k in keys}, state


def pile_thresholds(scene: Scene, particles: Particles, params: Params, tilts: Sequence[float],
                    fit: Sequence[str], *, load: str = "gravity", t_end: float,
                    tolerance: float = 1e-3, guess: Sequence[float] | None = None,
                    **threshold_kwargs) -> ThresholdsFn:
    """The :data:`ThresholdsFn` of a pile: its yield threshold of ``load`` at each tilt of
    ``tilts`` (radians), by :func:`~wetjax.studies.yielding.gradient_threshold` (smooth bridges:
    ``bridges="minimal_smooth"``), with the implicit derivatives of each threshold with respect
    to the ``fit`` parameters. Each evaluation starts from the previous thresholds (the first
    from ``guess``, default ``params``'s value of ``load``)."""
    from .yielding import gradient_threshold

    fit = tuple(fit)
    for name in fit:
        if name not in Params._fields or name in ("dt", load, "tilt"):
            raise InvalidInputError(f"cannot fit {name!r}: choose Params fields other than dt, "
                                    f"the load ({load}) and the tilt")
    previous = list(guess) if guess is not None else [float(getattr(params, load))] * len(tilts)
    if len(previous) != len(tilts):
        raise InvalidInputError("guess needs one value per tilt")

    def thresholds(values: dict):
        out, derivatives = [], {k: [] for k in fit}
        for k, tilt in enumerate(tilts):
            p = params.replace(tilt=float(tilt), **values)
            res = gradient_threshold(scene, particles, p, load, previous[k], t_end=t_end,
                                     tolerance=tolerance, sensitivity_to=fit,
                                     **threshold_kwargs)
            out.append(res.value)
            for name in fit:
                derivatives[name].append(res.sensitivities[name])
        previous[:] = out
        return np.asarray(out), {k: np.asarray(v) for k, v in derivatives.items()}

    return thresholds


def quasistatic_thresholds(scene: Scene, particles: Particles, params: Params,
                           tilts: Sequence[float], *, start: float,
                           **threshold_kwargs) -> ThresholdsFn:
    """The :data:`ThresholdsFn` of a pile's quasi-static yield thresholds in gravity at each
    tilt of ``tilts`` (radians): :func:`~wetjax.studies.statics.quasistatic_threshold` from
    ``start`` (the thesis's laws: sharp bridges, any repulsion), with its implicit
    dg_c/dS_c (1/(ds_k/dg) where a bridge reaching S_c ends the branch, 0 at a fold). Fits
    ``rupture_separation`` only. Each evaluation's :class:`QuasiStaticThreshold` results are
    appended to the function's ``results`` list (mechanism and critical bridge per tilt)."""
    from .statics import quasistatic_threshold

    tilts = [float(t) for t in tilts]
    if not tilts:
        raise InvalidInputError("tilts must name at least one tilt")
    results: list = []

    def thresholds(values: dict):
        if set(values) != {"rupture_separation"}:
            raise InvalidInputError(f"quasi-static thresholds fit rupture_separation only, got "
                                    f"{sorted(values)}")
        row = [quasistatic_threshold(scene, particles,
                                     params.replace(tilt=t, **values), start=start,
                                     **threshold_kwargs) for t in tilts]
        results.append(row)
        return (np.array([r.value for r in row]),
                {"rupture_separation": np.array([r.dload_dSc for r in row])})

    thresholds.results = results
    return thresholds
