"""Stage 2 of identification: Adam on per-spring log-stiffness through ``wp.Tape`` (``FrameTape``).

Every epoch runs the observed motion from rest in taped windows of ``window_frames`` frames, each
starting from the simulation's own (detached) state, as PhysTwin does with one frame per window;
``window_frames=0`` tapes the whole motion, so the gradient is the exact gradient of the summed
loss. The per-spring gradient may be averaged over neighbouring springs (``spring_smoother``).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from physflow.sim.errors import SimulationDivergedError
from physflow.sim.identify.loss import LossWeights, MotionObservation

__all__ = ["fit_springs", "frame_targets", "spring_smoother", "check_gradient_backend", "GRADIENT_BACKENDS",
           "STAGE2_GLOBALS"]

log = logging.getLogger("physflow.identify")
GRADIENT_BACKENDS = ("warp",)
STAGE2_GLOBALS = ("dashpot_damping", "drag_damping", "ground_elasticity", "ground_friction")
_STAGE2_LOG = (True, True, False, False)  # dashpot and drag are stepped in log space (kept > 0)
_STAGE2_BOUNDS = ((-np.inf, np.inf), (-np.inf, np.inf), (0.0, 1.0), (0.0, 2.0))


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, leave=False)



class _Adam:
    """Adam on a NumPy vector (Kingma & Ba; bias-corrected moments)."""

    def __init__(self, size: int, lr: float, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8):
        self.lr, self.b1, self.b2, self.eps = lr, beta1, beta2, eps
        self.m = np.zeros(size)
        self.v = np.zeros(size)
        self.t = 0

    def step(self, x: np.ndarray, grad: np.ndarray) -> np.ndarray:
        self.t += 1
        self.m = self.b1 * self.m + (1 - self.b1) * grad
        self.v = self.b2 * self.v + (1 - self.b2) * grad * grad
        m_hat = self.m / (1 - self.b1 ** self.t)
        v_hat = self.v / (1 - self.b2 ** self.t)
        return x - self.lr * m_hat / (np.sqrt(v_hat) + self.eps)


def frame_targets(observation: MotionObservation, particle_index: np.ndarray, t: int, weights: LossWeights,
                  device):
    """Loss targets of the step from frame t to t+1 (tracking at t+1, acceleration at t, cloud at t+1)."""
    from physflow.sim.identify.tape import FrameTargets

    vis = observation.visible
    pts = observation.points
    nvis = int(vis[t + 1].sum())
    track_w = vis[t + 1] / max(nvis, 1)
    accel = np.zeros_like(pts[0])
    accel_w = np.zeros(len(track_w))
    if t >= 1 and weights.acceleration > 0:
        ok = vis[t + 1] & vis[t] & vis[t - 1]
        accel = pts[t + 1] - 2.0 * pts[t] + pts[t - 1]
        accel_w = weights.acceleration * ok / max(int(ok.sum()), 1)
    cloud = None if observation.clouds is None else observation.clouds[t + 1]
    return FrameTargets(device, particle_index, pts[t + 1], track_w, accel, accel_w, cloud=cloud,
                        chamfer_weight=weights.chamfer if cloud is not None else 0.0)


def spring_smoother(model, length: float):
    """Row-normalised Gaussian averaging (S, S) sparse over spring rest midpoints, width ``length`` [m].

    Applied to the per-spring gradient before Adam: one spring's stiffness is weakly determined by
    the motion, a region's is not, so averaging over neighbours removes the per-spring noise while
    keeping the pattern free. None when ``length`` is 0.
    """
    if length <= 0:
        return None
    from scipy.sparse import coo_matrix
    from scipy.spatial import cKDTree

    ij = model.spring_indices.numpy().astype(np.int64)
    mid = 0.5 * (model.rest_positions[ij[:, 0]] + model.rest_positions[ij[:, 1]])
    pairs = cKDTree(mid).query_pairs(3.0 * length, output_type="ndarray")
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(len(mid))])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(len(mid))])
    w = np.exp(-0.5 * (np.linalg.norm(mid[rows] - mid[cols], axis=1) / length) ** 2)
    G = coo_matrix((w, (rows, cols)), shape=(len(mid), len(mid))).tocsr()
    return G.multiply(1.0 / np.asarray(G.sum(axis=1))).tocsr()


def _fixed_objective(model, observation: MotionObservation, idx, log_y, values, config) -> float:
    """Stage-1 objective [m] of the whole observed motion at fixed log Y and ``STAGE2_GLOBALS`` values.

    One forward simulation on ``config.backend``; ``model``'s stiffness and params are restored.
    Returns inf if the simulation diverges.
    """
    from physflow.sim.identify.fit import simulate_path
    from physflow.sim.identify.loss import trajectory_loss

    saved_y, saved_p = model.spring_log_stiffness.numpy().copy(), model.params
    try:
        model.spring_log_stiffness.assign(np.asarray(log_y, dtype=np.float32))
        model.params = saved_p.replace(**{n: float(v) for n, v in zip(STAGE2_GLOBALS, values)})
        loss = trajectory_loss(simulate_path(model, observation.controller_points, backend=config.backend),
                               observation, idx, config.weights)
    except SimulationDivergedError:
        loss = math.inf
    finally:
        model.spring_log_stiffness.assign(saved_y)
        model.params = saved_p
    return loss if math.isfinite(loss) else math.inf


def check_gradient_backend(backend: str) -> None:
    """Raise ``NotImplementedError`` for a backend without gradients (stage 2 needs Warp's tape)."""
    if backend not in GRADIENT_BACKENDS:
        raise NotImplementedError(f"backend {backend!r} has no gradients: stage 2 of identification backpropagates "
                                  f"through wp.Tape and needs one of {GRADIENT_BACKENDS}; run stage 1 with "
                                  f"{backend!r} (IdentifyConfig.backend) and stage 2 with 'warp'")


def fit_springs(model, observation: MotionObservation, *, config=None, backend: str = "warp"):
    """Stage 2: Adam on per-spring log Y and on the globals named in ``config.stage2_globals``.

    ``model`` supplies topology, params and the starting log Y; ``config`` an ``IdentifyConfig``
    (None: the defaults). Every epoch runs the observed motion from rest in taped windows of
    ``config.window_frames`` frames (0: all), each from the simulation's own (detached) state, with
    an Adam step per window (or per epoch). With ``config.keep_best`` the parameters returned are
    those (at the start, or after an epoch) whose forward simulation tracks the observation best
    (stage-1 objective), as PhysTwin keeps its best checkpoint: the truncated gradient is biased,
    and from a good stage-1 fit Adam can walk away from it. Returns (log Y (spring_count,),
    globals dict, per-epoch mean frame loss [m^2]).
    """
    from physflow.sim.identify.fit import IdentifyConfig
    from physflow.sim.identify.tape import FrameTape

    config = config or IdentifyConfig()
    check_gradient_backend(backend)
    if model.params.particle_collision:
        raise NotImplementedError("stage 2 does not differentiate particle-particle collision "
                                  f"({model.params.collision_switches}); set SimParams.particle_collision=False "
                                  "for identification")
    p = model.params
    idx = observation.check_model(model.rest_positions, model.controller_count, p.frame_dt)
    log_y = model.spring_log_stiffness.numpy().astype(np.float64)
    values = np.array([getattr(p, n) for n in STAGE2_GLOBALS], dtype=np.float64)
    learn = np.array([n in config.stage2_globals for n in STAGE2_GLOBALS])
    is_log = np.array(_STAGE2_LOG) & (values > 0)
    learn &= ~(np.array(_STAGE2_LOG) & (values <= 0))  # a zero dashpot/drag stays zero
    control = model.control()
    W = config.window_frames or observation.frame_count - 1
    tape = FrameTape(model, control, log_y, values, frames=W)
    targets = [frame_targets(observation, idx, t, config.weights, model.device)
               for t in range(observation.frame_count - 1)]
    smooth = spring_smoother(model, config.smoothing_length)
    adam_y = _Adam(len(log_y), config.adam_lr)
    adam_g = _Adam(len(values), config.global_lr)
    hi = math.log(p.spring_Y_max)
    lo = math.log(p.spring_Y_min) + 1e-3 if p.spring_Y_min > 0 else -math.inf
    bounds = np.array(_STAGE2_BOUNDS)
    path = observation.controller_points
    starts = list(range(0, len(targets), W))
    history = []
    best = (_fixed_objective(model, observation, idx, log_y, values, config), log_y.copy(), values.copy(), 0) \
        if config.keep_best else None
    bar = _progress(config.adam_epochs, "identify stage 2 (Adam)", config.progress)
    for epoch in range(config.adam_epochs):
        adam_y.lr, adam_g.lr = config.adam_lr * config.lr_decay ** epoch, config.global_lr * config.lr_decay ** epoch
        q = model.rest_positions.copy()
        qd = np.zeros_like(q)
        q_prev = q.copy()
        losses = []
        acc_y, acc_g = np.zeros_like(log_y), np.zeros_like(values)
        for t in starts:
            w = min(W, len(targets) - t)
            tape.set_history(q_prev)
            loss = tape.run(q, qd, path[t:t + w + 1], targets[t:t + w])
            if not math.isfinite(loss):
                raise SimulationDivergedError(f"stage 2 diverged in epoch {epoch}, frames {t}..{t + w}: loss {loss}",
                                              frame=t, particles=[])
            grad_y, grad_g = tape.backward()
            acc_y, acc_g = acc_y + np.nan_to_num(grad_y), acc_g + np.nan_to_num(grad_g)
            if config.step_every == "frame" or t == starts[-1]:
                g_y = acc_y if smooth is None else smooth @ acc_y
                log_y = np.clip(adam_y.step(log_y, g_y), lo, hi)
                tape.log_stiffness.assign(log_y.astype(np.float32))
                if learn.any() and config.global_lr > 0:
                    u = np.where(is_log, np.log(np.maximum(values, 1e-30)), values)
                    g = np.where(learn, acc_g * np.where(is_log, values, 1.0), 0.0)
                    u = np.where(learn, adam_g.step(u, g), u)
                    values = np.clip(np.where(is_log, np.exp(u), u), bounds[:, 0], bounds[:, 1])
                    tape.globals.assign(values.astype(np.float32))
                acc_y, acc_g = np.zeros_like(acc_y), np.zeros_like(acc_g)
            q, qd, q_prev = tape.final_state()
            losses.append(loss / w)
        history.append(float(np.mean(losses)))
        log.info("stage 2 epoch %d: mean frame loss %.6g m^2", epoch + 1, history[-1])
        if best is not None:
            objective = _fixed_objective(model, observation, idx, log_y, values, config)
            if objective < best[0]:
                best = (objective, log_y.copy(), values.copy(), epoch + 1)
        if bar is not None:
            bar.set_postfix(loss=f"{history[-1]:.3e}")
            bar.update(1)
    if bar is not None:
        bar.close()
    if best is not None:
        log.info("stage 2 keeps epoch %d of %d: tracking objective %.6g m", best[3], config.adam_epochs, best[0])
        log_y, values = best[1], best[2]
    return log_y, dict(zip(STAGE2_GLOBALS, values.tolist())), history
