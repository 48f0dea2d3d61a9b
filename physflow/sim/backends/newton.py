"""The "newton" backend: Newton's solvers on a Newton model of the physflow model.

solver="semi_implicit" (default; parity with the Warp backend): Newton's ``SolverSemiImplicit``
evaluates the object springs (ke = Y/L, kd = dashpot: Newton's spring is PhysTwin's exactly)
and integrates v1 = v0 + (f/m + g)·dt. The effects Newton lacks run as physflow Warp kernels on
Newton's own state arrays: the controller springs are added to ``particle_f`` before the step,
and after it the exponential drag and PhysTwin's impulse ground with time of impact replace
Newton's position update. So a trajectory equals the Warp backend's up to float rounding.

solver="xpbd" or "vbd" (planning): Newton's ``SolverXPBD`` / ``SolverVBD``, stable at much larger
dt (e.g. 1e-3 s instead of 5e-5 s) but not the same physics: springs become compliant
constraints (XPBD) or implicit springs (VBD). Controller points become kinematic Newton
particles (mass 0, not ACTIVE) per world, tied to the particles they hold by springs; drag and the impulse
ground are applied after each step as above. Particle–particle collision is not run.
``SimParams.controller_damping`` sets the controller particles' velocities XPBD damps with;
VBD damps the change of a spring's length over the step with the controller held where the
substep ends, which is PhysTwin's convention ("phystwin") whatever that setting says.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from physflow.kernels.reference import controller_stiffness as _controller_stiffness
from physflow.kernels.warp import spring_mass as K
from physflow.kernels.warp.spring_mass import PRUNED, box_contacts, ground_position, ground_velocity

from physflow.sim.model import Control, SpringMassModel, State
from physflow.sim.solver import register_backend

SOLVERS = ("semi_implicit", "xpbd", "vbd")


@wp.kernel
def drag_and_ground(q0: wp.array(dtype=wp.vec3), stride: int, offset: int, count: int, drag_factor: float,
                    ground_height: float, elasticity: float, friction: float, dt: float,
                    inv_mass: wp.array(dtype=float), box_lower: wp.array(dtype=wp.vec3),
                    box_upper: wp.array(dtype=wp.vec3), box_count: int,
                    q_out: wp.array(dtype=wp.vec3), qd_out: wp.array(dtype=wp.vec3)):
    """After a Newton step from q0: v <- v·exp(−dt·drag), then the impulse ground and
    x = x0 + v0·toi + v1·(dt − toi), then the ``box_count`` static boxes (corners [m]).

    Acts on Newton particle w·stride + offset + i for i < count (the object particles of world w).
    A pinned particle (physflow inverse mass 0; Newton keeps its velocity) gets v = 0 and stays at x0.
    """
    t = wp.tid()
    k = (t // count) * stride + offset + t % count
    x = q0[k]
    v0 = qd_out[k] * drag_factor
    if inv_mass[t % count] == 0.0:
        v0 = wp.vec3(0.0)
    v1 = ground_velocity(x, v0, ground_height, elasticity, friction, dt)
    x1, v2 = box_contacts(x, ground_position(x, v0, v1, ground_height, dt), v1, box_lower, box_upper, box_count,
                          elasticity, friction, dt)
    q_out[k] = x1
    qd_out[k] = v2


@wp.kernel
def copy_strided(src: wp.array(dtype=wp.vec3), src_stride: int, src_offset: int, dst: wp.array(dtype=wp.vec3),
                 dst_stride: int, dst_offset: int, count: int):
    """dst[w·dst_stride + dst_offset + i] = src[w·src_stride + src_offset + i] for i < count."""
    t = wp.tid()
    w = t // count
    i = t % count
    dst[w * dst_stride + dst_offset + i] = src[w * src_stride + src_offset + i]


@wp.kernel
def spring_coefficients(stiffness: wp.array(dtype=float), spring_k: wp.array(dtype=float), dashpot: float,
                        spring_count: int, stride: int, ke: wp.array(dtype=float), kd: wp.array(dtype=float)):
    """Newton's ke = Y/L [N/m] and kd = dashpot of object spring s in world w (both 0 for a pruned spring)."""
    t = wp.tid()
    s = t % spring_count
    k = (t // spring_count) * stride + s
    if stiffness[s] > PRUNED:
        ke[k] = spring_k[s]
        kd[k] = dashpot
    else:
        ke[k] = 0.0
        kd[k] = 0.0


@wp.kernel
def attachment_springs(attach_particle: wp.array(dtype=wp.int32), attach_rest: wp.array(dtype=float),
                       controller_stiffness: float, dashpot: float, particle_count: int, controller_count: int,
                       capacity: int, spring_count: int, indices: wp.array(dtype=wp.int32),
                       rest: wp.array(dtype=float), ke: wp.array(dtype=float), kd: wp.array(dtype=float)):
    """Newton springs of the controller attachments (planning solvers): slot k of world w -> spring.

    World w's Newton particles are its N object particles then its C controller particles;
    its springs are its S object springs then C·capacity attachment slots (ke = 0 when empty).
    """
    k = wp.tid()
    slots = controller_count * capacity
    w = k // slots
    c = (k % slots) // capacity
    stride = particle_count + controller_count
    s = w * (spring_count + slots) + spring_count + k % slots
    p = attach_particle[k]
    indices[2 * s] = w * stride + particle_count + c
    if p >= 0 and controller_stiffness > PRUNED:
        indices[2 * s + 1] = w * stride + p
        rest[s] = attach_rest[k]
        ke[s] = controller_stiffness / attach_rest[k]
        kd[s] = dashpot
    else:  # an empty slot: a zero spring to the world's particle 0 (finite length, no force)
        indices[2 * s + 1] = w * stride
        rest[s] = 1.0
        ke[s] = 0.0
        kd[s] = 0.0


def spring_graph_colors(spring_indices, particle_count: int) -> list[np.ndarray]:
    """Greedy colouring of the spring graph: no spring joins two particles of one colour.

    Returns the particle indices of each colour (every particle in exactly one).
    """
    neighbours = [[] for _ in range(particle_count)]
    for i, j in np.asarray(spring_indices).reshape(-1, 2):
        neighbours[i].append(j)
        neighbours[j].append(i)
    color = np.full(particle_count, -1)
    for i in np.argsort([-len(n) for n in neighbours], kind="stable"):  # most connected first
        used = {color[j] for j in neighbours[i]}
        color[i] = next(k for k in range(len(used) + 1) if k not in used)
    return [np.nonzero(color == k)[0] for k in range(color.max() + 1)]


def build_newton_model(model: SpringMassModel, *, with_controllers: bool, device):
    """A ``newton.Model``: per world the N particles and S springs of ``model`` (pruned ones kept,
    with ke = kd = 0 set per frame), and with_controllers: C kinematic particles and C·capacity
    attachment springs. Pinned particles get mass 0. Particle–particle contact is off."""
    import newton

    p, h = model.params, model.host_arrays()
    builder = newton.ModelBuilder(up_axis=newton.Axis.Z, gravity=tuple(p.gravity))
    mass = np.where(h["particle_pinned"], 0.0, h["particle_mass"])  # Newton pins with mass 0
    C = model.controller_count if with_controllers else 0
    for _ in range(model.world_count):
        builder.begin_world()
        start = builder.particle_count
        for x, m in zip(model.rest_positions, mass):
            builder.add_particle(tuple(map(float, x)), (0.0, 0.0, 0.0), float(m), radius=0.001)
        for c in range(C):  # kinematic: not ACTIVE, so no solver moves it; physflow sets it every substep
            builder.add_particle((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, radius=0.001, flags=0)
        for i, j in h["spring_indices"]:
            builder.add_spring(start + int(i), start + int(j), 0.0, 0.0, 0.0)
        for c in range(C * model.attach_capacity):
            ctrl = start + model.particle_count + c // model.attach_capacity
            builder.add_spring(ctrl, start, 0.0, 0.0, 0.0)
        builder.end_world()
    if with_controllers:  # VBD's Gauss-Seidel needs colours; Newton's colouring ignores springs
        stride = model.particle_count + C
        groups = spring_graph_colors(h["spring_indices"], model.particle_count)
        groups[-1] = np.concatenate([groups[-1], model.particle_count + np.arange(C)])
        builder.set_coloring([np.concatenate([w * stride + g for w in range(model.world_count)]) for g in groups])
    nm = builder.finalize(device=str(device))
    nm.particle_grid = None
    nm.particle_max_radius = 0.0  # XPBD skips particle-particle contact only then
    S = model.spring_count
    if S:
        stride = S + C * model.attach_capacity
        rest = np.zeros((model.world_count, stride), np.float32)
        rest[:, :S] = h["spring_rest_length"]
        rest[:, S:] = 1.0
        nm.spring_rest_length.assign(rest.ravel())
    return nm


@register_backend("newton")
class NewtonBackend:
    """Newton solvers with physflow's drag, impulse ground and controller springs.

    Args:
        solver: "semi_implicit" (parity with "warp"), "xpbd" or "vbd" (planning at large dt).
        iterations: constraint / Gauss–Seidel iterations of XPBD or VBD per step.
        planning_elasticity: ground restitution e of XPBD/VBD (default 0). At a large dt a resting
            particle re-bounces every step and an implicit step turns that into energy, so the
            planning solvers default to an inelastic ground; friction is the model's.
        mode: "graph" (a frame's launches captured once per (state, control) and replayed: a
            CUDA graph or Warp's CPU replay; default for semi_implicit) or "eager" (default for
            XPBD/VBD, whose steps allocate).
    """

    def __init__(self, model: SpringMassModel, *, solver: str = "semi_implicit", iterations: int | None = None,
                 mode: str | None = None, planning_elasticity: float = 0.0):
        import newton

        if solver not in SOLVERS:
            raise ValueError(f"unknown newton solver {solver!r}; choose one of {SOLVERS}")
        mode = mode or ("graph" if solver == "semi_implicit" else "eager")
        if mode not in ("graph", "eager") or (mode == "graph" and solver != "semi_implicit"):
            raise ValueError(f"newton mode {mode!r} is not available for solver {solver!r}: "
                             "use 'graph' or 'eager' with semi_implicit, 'eager' with xpbd/vbd")
        if not 0.0 <= planning_elasticity <= 1.0:
            raise ValueError(f"planning_elasticity must lie in [0, 1], got {planning_elasticity!r}")
        self.mode = mode
        self._graphs: dict = {}
        if model.params.particle_collision:
            raise ValueError("the newton backend does not run particle-particle collision "
                             f"({model.params.collision_switches}); use backend 'warp' or 'taichi'")
        if iterations is not None and solver == "semi_implicit":
            raise ValueError("iterations applies to solver='xpbd' or 'vbd' only")
        self.model, self.solver_name = model, solver
        planning = solver != "semi_implicit"
        self._ground_elasticity = planning_elasticity if planning else model.params.ground_elasticity
        self._C = model.controller_count if planning else 0
        self._stride = model.particle_count + self._C
        self._spring_stride = model.spring_count + self._C * model.attach_capacity
        self.newton_model = build_newton_model(model, with_controllers=planning, device=model.device)
        if solver == "semi_implicit":
            self.solver = newton.solvers.SolverSemiImplicit(self.newton_model)
        elif solver == "xpbd":
            self.solver = newton.solvers.SolverXPBD(self.newton_model, iterations=iterations or 2)
        else:
            self.solver = newton.solvers.SolverVBD(self.newton_model, iterations=iterations or 10)
        d = model.device
        self._s = [self.newton_model.state(), self.newton_model.state()]
        self._x0 = wp.zeros_like(self._s[0].particle_q)  # positions at the start of a planning step
        n = max(model.world_count * model.controller_count, 1)
        self._cq = [wp.zeros(n, dtype=wp.vec3, device=d) for _ in range(2)]
        self._zero_cqd = wp.zeros(n, dtype=wp.vec3, device=d)
        self._stiffness = wp.zeros(max(model.spring_count, 1), dtype=float, device=d)
        self._spring_k = wp.zeros(max(model.spring_count, 1), dtype=float, device=d)

    # -- boundary ------------------------------------------------------------------------------
    def _copy(self, src, src_stride, dst, dst_stride, count):
        if count:
            wp.launch(copy_strided, dim=self.model.world_count * count, device=self.model.device,
                      inputs=[src, src_stride, 0, dst, dst_stride, 0, count])

    def _load(self, state: State, control: Control) -> None:
        m, p, d = self.model, self.model.params, self.model.device
        N, nm = m.particle_count, self.newton_model
        self._copy(state.particle_q, N, self._s[0].particle_q, self._stride, N)
        self._copy(state.particle_qd, N, self._s[0].particle_qd, self._stride, N)
        if m.controller_count:
            wp.copy(self._cq[0], state.controller_q)
        if m.spring_count:
            wp.launch(K.compute_spring_stiffness, dim=m.spring_count, device=d,
                      inputs=[m.spring_log_stiffness, m.spring_rest_length, p.spring_Y_min, p.spring_Y_max],
                      outputs=[self._stiffness, self._spring_k])
            wp.launch(spring_coefficients, dim=m.world_count * m.spring_count, device=d,
                      inputs=[self._stiffness, self._spring_k, p.dashpot_damping, m.spring_count,
                              self._spring_stride], outputs=[nm.spring_stiffness, nm.spring_damping])
        if self._C:
            cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
            wp.launch(attachment_springs, dim=len(control.attach_particle), device=d,
                      inputs=[control.attach_particle, control.attach_rest, cy, p.dashpot_damping, N, self._C,
                              m.attach_capacity, m.spring_count],
                      outputs=[nm.spring_indices, nm.spring_rest_length, nm.spring_stiffness, nm.spring_damping])

    def _store(self, state: State, slot: int) -> None:
        m = self.model
        N = m.particle_count
        self._copy(self._s[slot].particle_q, self._stride, state.particle_q, N, N)
        self._copy(self._s[slot].particle_qd, self._stride, state.particle_qd, N, N)
        if m.controller_count:
            wp.copy(state.controller_q, self._cq[slot])

    # -- the Solver backend interface ----------------------------------------------------------
    def step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        self._load(state_in, control)
        self._substep(0, 1, control, float(dt))
        self._store(state_out, 1)

    def simulate_frame(self, state: State, control: Control, substeps: int) -> None:
        if self.mode == "graph":
            key = (id(state), id(control), substeps)
            if key not in self._graphs:
                self._frame(state, control, substeps)  # loads the modules before the capture
                with wp.ScopedCapture(device=self.model.device) as cap:
                    self._frame(state, control, substeps)
                self._graphs[key] = (cap.graph, state, control)  # keep the captured buffers alive
                return
            wp.capture_launch(self._graphs[key][0])
            return
        self._frame(state, control, substeps)

    def invalidate(self) -> None:
        """Forget captured graphs (after replacing arrays of the model, state or control)."""
        self._graphs.clear()

    def _frame(self, state: State, control: Control, substeps: int) -> None:
        self._load(state, control)
        a = 0
        for _ in range(substeps):
            self._substep(a, 1 - a, control, self.model.params.dt)
            a = 1 - a
        self._store(state, a)

    def _substep(self, a: int, b: int, control: Control, dt: float) -> None:
        m, p, d = self.model, self.model.params, self.model.device
        B, N, C = m.world_count, m.particle_count, m.controller_count
        s0, s1 = self._s[a], self._s[b]
        s0.clear_forces()
        if C:
            wp.launch(K.move_controllers, dim=B * C, device=d,
                      inputs=[self._cq[a], control.controller_qd, dt], outputs=[self._cq[b]])
            if self._C:  # kinematic Newton particles, placed where the substep ends (as the Warp kernels do)
                # XPBD damps with these velocities: zero ones give PhysTwin's controller damping
                cqd = control.controller_qd if p.controller_velocity_scale else self._zero_cqd
                for s in (s0, s1):
                    self._copy_controllers(self._cq[b], s.particle_q)
                    self._copy_controllers(cqd, s.particle_qd)
            else:
                cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
                wp.launch(K.eval_controller_springs, dim=len(control.attach_particle), device=d,
                          inputs=[s0.particle_q, s0.particle_qd, self._cq[b], control.controller_qd,
                                  control.attach_particle, control.attach_rest, cy, p.dashpot_damping,
                                  p.controller_velocity_scale, N, C],
                          outputs=[s0.particle_f])
        x0 = s0.particle_q
        if self.solver_name != "semi_implicit":  # XPBD and VBD overwrite state_in's positions
            wp.copy(self._x0, s0.particle_q)
            x0 = self._x0
        self.solver.step(s0, s1, None, None, dt)
        wp.launch(drag_and_ground, dim=B * N, device=d,
                  inputs=[x0, self._stride, 0, N, math.exp(-dt * p.drag_damping), p.ground_height,
                          self._ground_elasticity, p.ground_friction, dt, m.particle_inv_mass, *m.box_arrays()],
                  outputs=[s1.particle_q, s1.particle_qd])

    def _copy_controllers(self, src: wp.array, dst: wp.array) -> None:
        wp.launch(copy_strided, dim=self.model.world_count * self._C, device=self.model.device,
                  inputs=[src, self._C, 0, dst, self._stride, self.model.particle_count, self._C])
