"""One frame of substeps recorded on a ``wp.Tape``: the gradient engine of stage 2.

PhysTwin truncates backpropagation to one frame: from the simulated state at frame t (detached),
run the frame's substeps with fresh arrays per substep (so the tape's adjoints read the values
of their own substep), compute the loss against frame t+1, and backpropagate to the per-spring
log-stiffness and the global scalars (dashpot, drag, ground restitution and friction).
``FrameTape`` owns those per-substep arrays and reuses them frame after frame. World 0 only;
particle–particle collision is not part of it.
"""

from __future__ import annotations


import numpy as np
import warp as wp

from physflow.kernels.reference import controller_stiffness
from physflow.kernels.warp import spring_mass as K

from physflow.sim.identify import kernels as IK
from physflow.sim.model import SpringMassModel

__all__ = ["FrameTape", "FrameTargets"]


class FrameTargets:
    """Device copies of one frame's loss targets (built once per frame of the observation).

    Args:
        particle_index: (K,) tracked particles.
        target: (K, 3) observed positions at frame t+1 [m]; track_weight (K,) 1/visible-count or 0.
        target_accel: (K, 3) observed second differences at t [m]; accel_weight (K,).
        cloud: (M, 3) observed cloud at t+1 [m] or None; chamfer_weight: weight/M.
    """

    def __init__(self, device, particle_index, target, track_weight, target_accel, accel_weight,
                 cloud=None, chamfer_weight=0.0):
        f32 = np.float32
        self.particle_index = wp.array(np.asarray(particle_index, dtype=np.int32), dtype=wp.int32, device=device)
        self.target = wp.array(np.asarray(target, dtype=f32), dtype=wp.vec3, device=device)
        self.track_weight = wp.array(np.asarray(track_weight, dtype=f32), dtype=float, device=device)
        self.target_accel = wp.array(np.asarray(target_accel, dtype=f32), dtype=wp.vec3, device=device)
        self.accel_weight = wp.array(np.asarray(accel_weight, dtype=f32), dtype=float, device=device)
        self.cloud = None
        if cloud is not None and len(cloud) and chamfer_weight > 0:
            self.cloud = wp.array(np.asarray(cloud, dtype=f32), dtype=wp.vec3, device=device)
            self.nearest = wp.zeros(len(cloud), dtype=wp.int32, device=device)
        self.chamfer_weight = float(chamfer_weight)


def _csr(rows: np.ndarray, count: int, *columns: np.ndarray):
    """Group entries by ``rows`` into CSR: (offsets (count+1,), columns sorted by row...)."""
    order = np.argsort(rows, kind="stable")
    offsets = np.zeros(count + 1, dtype=np.int32)
    np.add.at(offsets, rows + 1, 1)
    return (np.cumsum(offsets).astype(np.int32), *[np.asarray(c)[order] for c in columns])


class FrameTape:
    """Differentiable window of up to ``frames`` frames of ``model`` (world 0); PhysTwin: 1 frame.

    Each substep is one ``substep_gather`` launch reading substep s and writing s+1.

    Attributes:
        log_stiffness: (spring_count,) log Y, requires_grad — the optimised per-spring values.
        globals: [dashpot, drag, ground restitution e, ground friction mu], requires_grad.
        loss: (1,) the last frame's loss [m^2].
    """

    def __init__(self, model: SpringMassModel, control, log_stiffness: np.ndarray, global_values=None, *,
                 frames: int = 1):
        p, d = model.params, model.device
        self.model = model
        self.substeps = S = int(p.substeps)
        self.frames = int(frames)
        if self.frames < 1:
            raise ValueError(f"FrameTape needs frames >= 1, got {frames}")
        if p.boxes:
            raise ValueError(f"FrameTape (identification) does not run box obstacles (SimParams.boxes holds "
                             f"{len(p.boxes)}); identify on params without boxes")
        N, C = model.particle_count, model.controller_count
        F = self.frames
        if global_values is None:
            global_values = (p.dashpot_damping, p.drag_damping, p.ground_elasticity, p.ground_friction)

        def vec(n, grad=True):
            return wp.zeros(max(n, 0), dtype=wp.vec3, device=d, requires_grad=grad)

        def ints(a):
            return wp.array(np.asarray(a, dtype=np.int32), dtype=wp.int32, device=d)

        self.q = [vec(N) for _ in range(F * S + 1)]
        self.qd = [vec(N) for _ in range(F * S + 1)]
        self.controller_q = vec((F * S + 1) * C, grad=False)
        self.controller_qd = vec(F * C, grad=False)
        springs = model.spring_indices.numpy().astype(np.int64)
        sid = np.arange(len(springs))
        rows = np.concatenate([springs[:, 0], springs[:, 1]])
        off, spring, other = _csr(rows, N, np.concatenate([sid, sid]), np.concatenate([springs[:, 1], springs[:, 0]]))
        self.adj = (ints(off), ints(spring), ints(other))
        cap = model.attach_capacity
        ap = control.attach_particle.numpy()[: C * cap]
        ar = control.attach_rest.numpy()[: C * cap]
        slot = np.flatnonzero(ap >= 0)
        off, ctrl, rest = _csr(ap[slot].astype(np.int64), N, slot // max(cap, 1), ar[slot])
        self.att = (ints(off), ints(ctrl), wp.array(rest.astype(np.float32), dtype=float, device=d))
        self.controller_Y = controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
        self.log_stiffness = wp.array(np.asarray(log_stiffness, dtype=np.float32), dtype=float, device=d,
                                      requires_grad=True)
        self.globals = wp.array(np.asarray(global_values, dtype=np.float32), dtype=float, device=d,
                                requires_grad=True)
        self.stiffness = wp.zeros(model.spring_count, dtype=float, device=d, requires_grad=True)
        self.spring_k = wp.zeros(model.spring_count, dtype=float, device=d, requires_grad=True)
        self.loss = wp.zeros(1, dtype=float, device=d, requires_grad=True)
        self.q_prev = vec(N, grad=False)
        self._frames_run = 0
        self.tape = wp.Tape()

    # -- forward -------------------------------------------------------------------------------
    def _substep(self, s: int) -> None:
        m, p, d = self.model, self.model.params, self.model.device
        C = m.controller_count
        wp.launch(IK.substep_gather, dim=m.particle_count, device=d,
                  inputs=[self.q[s], self.qd[s], self.controller_q, (s + 1) * C, self.controller_qd,
                          (s // self.substeps) * C, *self.adj, self.spring_k, self.stiffness, *self.att,
                          self.controller_Y, p.controller_velocity_scale, m.particle_inv_mass, wp.vec3(*p.gravity),
                          p.dt, p.ground_height,
                          self.globals],
                  outputs=[self.q[s + 1], self.qd[s + 1]])

    def run(self, q0: np.ndarray, qd0: np.ndarray, controller_path: np.ndarray, targets=None,
            record: bool = True) -> float:
        """Simulate len(controller_path) − 1 frames (at most ``frames``) from (q0, qd0) [m, m/s].

        controller_path: (W+1, C, 3) controller positions [m] at the window's frame boundaries
        (constant velocity within a frame). targets: None or W ``FrameTargets`` (frame f's loss
        at its end). Returns the summed loss; with ``record`` the launches go on the tape (call
        ``backward`` next).
        """
        m, d = self.model, self.model.device
        path = np.asarray(controller_path, dtype=np.float64).reshape(len(controller_path), -1, 3)
        W = len(path) - 1
        if not 1 <= W <= self.frames:
            raise ValueError(f"FrameTape holds 1..{self.frames} frames, got a path of {len(path)} boundaries")
        S = self.substeps
        self.q[0].assign(np.asarray(q0, dtype=np.float32).reshape(-1, 3))
        self.qd[0].assign(np.asarray(qd0, dtype=np.float32).reshape(-1, 3))
        if m.controller_count:
            vel = (path[1:] - path[:-1]) / m.params.frame_dt  # (W, C, 3)
            steps = np.arange(S)[None, :, None, None] * m.params.dt
            rows = (path[:-1, None] + steps * vel[:, None]).reshape(-1, m.controller_count, 3)
            rows = np.concatenate([rows, path[-1:]], axis=0)
            cq = np.zeros((self.frames * S + 1, m.controller_count, 3), dtype=np.float32)
            cq[: len(rows)] = rows
            cqd = np.zeros((self.frames, m.controller_count, 3), dtype=np.float32)
            cqd[:W] = vel
            self.controller_q.assign(cq.reshape(-1, 3))
            self.controller_qd.assign(cqd.reshape(-1, 3))
        self.loss.zero_()
        self.tape.reset()
        self._frames_run = W
        if record:
            with self.tape:
                self._forward(W, targets)
        else:
            self._forward(W, targets)
        clouds = [(f, tg) for f, tg in enumerate(targets or []) if tg.cloud is not None]
        for f, tg in clouds:
            # the nearest-particle pairing is a discrete choice, made outside the tape
            wp.launch(IK.nearest_particle, dim=len(tg.cloud), device=d,
                      inputs=[self.q[(f + 1) * S], tg.cloud, m.particle_count], outputs=[tg.nearest])
        if clouds:
            if record:
                with self.tape:
                    self._chamfer(clouds)
            else:
                self._chamfer(clouds)
        return float(self.loss.numpy()[0])

    def _forward(self, W: int, targets) -> None:
        m, p, d = self.model, self.model.params, self.model.device
        S = self.substeps
        if m.spring_count:
            wp.launch(K.compute_spring_stiffness, dim=m.spring_count, device=d,
                      inputs=[self.log_stiffness, m.spring_rest_length, p.spring_Y_min, p.spring_Y_max],
                      outputs=[self.stiffness, self.spring_k])
        for f in range(W):
            for s in range(f * S, (f + 1) * S):
                self._substep(s)
            if targets is not None:
                tg = targets[f]
                prev = self.q_prev if f == 0 else self.q[(f - 1) * S]
                wp.launch(IK.tracking_acceleration_loss, dim=len(tg.target), device=d,
                          inputs=[self.q[(f + 1) * S], self.q[f * S], prev, tg.particle_index, tg.target,
                                  tg.track_weight, tg.target_accel, tg.accel_weight],
                          outputs=[self.loss])

    def _chamfer(self, clouds) -> None:
        for f, tg in clouds:
            wp.launch(IK.chamfer_loss, dim=len(tg.cloud), device=self.model.device,
                      inputs=[self.q[(f + 1) * self.substeps], tg.cloud, tg.nearest,
                              tg.chamfer_weight / len(tg.cloud)],
                      outputs=[self.loss])

    # -- backward ------------------------------------------------------------------------------
    def backward(self) -> tuple[np.ndarray, np.ndarray]:
        """Gradients of the last recorded loss: (d loss / d log Y (spring_count,), d loss / d globals (4,))."""
        self.tape.backward(loss=self.loss)
        grad_y = self.log_stiffness.grad.numpy().astype(np.float64).copy()
        grad_c = self.globals.grad.numpy().astype(np.float64).copy()
        self.tape.zero()
        return grad_y, grad_c

    def set_history(self, q_prev: np.ndarray) -> None:
        """Simulated positions one frame before the window [m] (N, 3), for the acceleration term."""
        self.q_prev.assign(np.asarray(q_prev, dtype=np.float32).reshape(-1, 3))

    def final_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (N, 3), velocities (N, 3), positions one frame earlier (N, 3)) at the window's end."""
        end = self._frames_run * self.substeps
        return (self.q[end].numpy().astype(np.float64), self.qd[end].numpy().astype(np.float64),
                self.q[end - self.substeps].numpy().astype(np.float64))
