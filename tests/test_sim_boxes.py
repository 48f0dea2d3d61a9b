"""Static box obstacles (``SimParams.boxes``): closed-form contacts on the Warp kernels and the
NumPy reference, a soft cube against a wall, and the backends without boxes refusing them."""

import numpy as np
import pytest

from physflow.kernels import reference
from physflow.sim import SimParams, Solver, SpringMassBuilder

from test_sim_physics import _energy

G = 9.8
BLOCK = ((0.0, 0.0, 0.05), (0.05, 0.05, 0.05))  # a 10 cm cube standing on the ground: top face at z = 0.1
WALL = ((0.1, 0.0, 0.05), (0.01, 0.2, 0.05))  # a wall on the ground: its face towards the origin at x = 0.09
FACE = np.float32(0.09)  # the face as the float32 kernels hold it
CONTACT_MODES = ["fused", "eager"]  # the frame kernel and the per-effect kernels


def _particles(points, velocities, **params):
    b = SpringMassBuilder()
    b.add_particles(points, mass=0.1)
    model = b.finalize("cpu", params=SimParams(**params))
    state = model.state()
    state.set_velocities(velocities)
    return model, state


def _reference(model, state, substeps):
    """The NumPy reference from ``state`` (no controllers): final (q, qd), float64."""
    q, qd = state.positions()[0].astype(np.float64), state.velocities()[0].astype(np.float64)
    empty = np.zeros((0, 3))
    for _ in range(substeps):
        q, qd, _ = reference.step(q, qd, empty, empty, np.zeros(0, np.int32), np.zeros(0), model.host_arrays(),
                                  model.params)
    return q, qd


@pytest.mark.parametrize("mode", CONTACT_MODES)
def test_particle_comes_to_rest_on_the_box_top_and_its_neighbour_on_the_ground(mode):
    model, state = _particles([[0.01, -0.02, 0.15], [0.2, 0.0, 0.15]], np.zeros((2, 3)), boxes=(BLOCK,),
                              ground_elasticity=0.0, drag_damping=0.0, substeps=1000)
    Solver(model, mode=mode).simulate(state, model.control(), frames=5)  # 0.25 s: they land after 0.10 and 0.17 s
    q, v = state.positions()[0], state.velocities()[0]
    assert q[0, 2] == pytest.approx(0.1, abs=1e-4)
    assert q[1, 2] == pytest.approx(0.0, abs=1e-4)
    np.testing.assert_allclose(q[:, :2], [[0.01, -0.02], [0.2, 0.0]], atol=1e-6)  # fell straight down
    assert np.abs(v).max() < 1e-3
    ref_q, _ = _reference(model, model.state(), 5 * 1000)  # from the same start, at rest
    np.testing.assert_allclose(q, ref_q, atol=1e-5)


@pytest.mark.parametrize("mode", CONTACT_MODES)
@pytest.mark.parametrize("e", [0.0, 0.5])
def test_particle_sliding_into_a_wall_gets_the_ground_contact_rule(mode, e):
    """Gravity off, no drag: it meets the face at t = 0.09 s with v = (1, 0.5, 0) m/s and leaves with
    v_n = −e·1 and v_t = 0.5·max(0, 1 − μ(1+e)·1/0.5) (the ground's friction rule)."""
    mu, vx, vy, T = 0.3, 1.0, 0.5, 0.2
    model, state = _particles([[0.0, 0.0, 0.05]], [[vx, vy, 0.0]], boxes=(WALL,), gravity=(0.0, 0.0, 0.0),
                              drag_damping=0.0, ground_elasticity=e, ground_friction=mu, substeps=100)
    solver = Solver(model, mode=mode)
    xs = []
    for _ in range(40):  # 40 frames of 5 ms
        solver.simulate(state, model.control(), frames=1)
        xs.append(state.positions()[0, 0, 0])
    t_hit = FACE / vx
    vy_after = vy * max(0.0, 1.0 - mu * (1.0 + e) * vx / vy)
    np.testing.assert_allclose(state.velocities()[0, 0], [-e * vx, vy_after, 0.0], atol=1e-6)
    expected = [FACE - e * vx * (T - t_hit), vy * t_hit + vy_after * (T - t_hit), 0.05]
    np.testing.assert_allclose(state.positions()[0, 0], expected, atol=2e-5)
    assert max(xs) <= FACE  # never past the face


def test_particle_sliding_on_the_ground_stops_at_the_wall():
    """On the ground (μ = 0.3) at 1 m/s towards the wall 9 cm away: it arrives after t with
    t − μg·t²/2 = 0.09 m, at 1 − μg·t m/s, and then rests against the face, never inside."""
    mu = 0.3
    model, state = _particles([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], boxes=(WALL,), ground_elasticity=0.0,
                              ground_friction=mu, drag_damping=0.0, substeps=20)
    solver = Solver(model)
    t_hit = (1.0 - np.sqrt(1.0 - 2.0 * mu * G * FACE)) / (mu * G)
    xs, speeds = [], []
    for _ in range(200):  # 1 ms frames
        solver.simulate(state, model.control(), frames=1)
        xs.append(state.positions()[0, 0, 0])
        speeds.append(state.velocities()[0, 0, 0])
    xs = np.array(xs)
    frame = int(np.argmax(xs >= FACE))  # the first frame at the face
    assert xs.max() == FACE
    assert (frame + 1) * 1e-3 == pytest.approx(t_hit, abs=1.5e-3)
    assert speeds[frame - 1] == pytest.approx(1.0 - mu * G * t_hit, abs=2e-2)  # still sliding just before
    np.testing.assert_array_equal(xs[frame:], FACE)
    np.testing.assert_allclose(state.velocities()[0, 0], 0.0, atol=1e-6)
    assert state.positions()[0, 0, 2] == pytest.approx(0.0, abs=1e-6)


def _cube(params, *, at, velocity):
    """A 4×4×4 spring-mass cube of 1 cm spacing (unit masses) with its lower corner at ``at``, moving."""
    b = SpringMassBuilder()
    grid = np.stack(np.meshgrid(*[np.arange(4) * 0.01] * 3, indexing="ij"), -1).reshape(-1, 3)
    b.add_particles(grid + np.asarray(at))  # unit masses, as PhysTwin
    b.add_springs_from_points(radius=0.018, stiffness=3e3)
    model = b.finalize("cpu", params=params)
    state = model.state()
    state.set_velocities(np.tile(velocity, (model.particle_count, 1)))
    return model, state


@pytest.mark.parametrize("mode", CONTACT_MODES)
def test_soft_cube_thrown_at_a_wall_stays_outside_and_loses_energy(mode):
    params = SimParams(boxes=(WALL,), ground_elasticity=0.0, ground_friction=0.3, dashpot_damping=10.0,
                       drag_damping=0.0, substeps=40)
    model, state = _cube(params, at=(0.03, -0.015, 0.02), velocity=(3.0, 0.5, 1.0))
    solver = Solver(model, mode=mode)
    energies, reach = [_energy(model, state)], []
    for _ in range(100):  # 0.2 s in frames of 2 ms
        solver.simulate(state, model.control(), frames=1)
        energies.append(_energy(model, state))
        reach.append(state.positions()[0, :, 0].max())
    rises = np.diff(energies)
    assert max(reach) <= FACE
    assert np.sum(np.array(reach) == FACE) >= 5  # it was pressed against the face for a while
    assert rises.max() <= 1e-6 * energies[0]  # never gains energy (measured: falls every frame)
    assert energies[-1] < 0.5 * energies[0]


BIN = (((0.1, 0.0, 0.005), (0.1, 0.1, 0.005)), ((0.17, 0.0, 0.04), (0.005, 0.1, 0.04)))  # floor, wall: edges overlap
BIN_SUBSTEPS = 400
# every backend path that runs boxes; particle collision on where the path has it, so the
# ground-and-boxes kernel after the collision impulses is compared too
BOX_CASES = [("warp", {"mode": "eager"}, True), ("warp", {"mode": "graph"}, False), ("warp", {"mode": "fused"}, False),
             ("warp", {"mode": "tiled"}, False), ("warp-gather", {"mode": "eager"}, True),
             ("warp-gather", {"mode": "graph"}, False), ("newton", {"mode": "graph"}, False),
             ("taichi", {"mode": "eager"}, True), ("taichi", {"mode": "gather"}, False),
             ("taichi", {"mode": "ranges", "threads": 2}, False)]


def _bin_cube(collision):
    """A cube thrown into the corner of a bin's floor and wall, and its velocities."""
    params = SimParams(boxes=BIN, ground_elasticity=0.3, ground_friction=0.4, substeps=100,
                       particle_collision=collision, collision_dist=0.005)
    return _cube(params, at=(0.12, -0.015, 0.012), velocity=(2.5, 0.3, -0.5))


@pytest.fixture(scope="module")
def bin_reference():
    """Reference (q, qd) of the bin cube after BIN_SUBSTEPS substeps (one object: collision changes nothing)."""
    model, state = _bin_cube(False)
    return _reference(model, state, BIN_SUBSTEPS)


def test_bin_reference_hits_both_boxes(bin_reference):
    """Guard: in the parity run both the floor (top z = 0.01) and the wall (face x = 0.165) stop
    particles that would have passed them without boxes."""
    ref_q, _ = bin_reference
    model, state = _bin_cube(False)
    model.params = model.params.replace(boxes=())
    free = _reference(model, state, BIN_SUBSTEPS)[0]
    assert free[:, 2].min() < 0.01 - 2e-3 and ref_q[:, 2].min() >= 0.01 - 1e-9
    assert free[:, 0].max() > 0.165 + 5e-3 and ref_q[:, 0].max() <= 0.165 + 1e-9


@pytest.mark.parametrize("backend, options, collision", BOX_CASES,
                         ids=[f"{b}-{o['mode']}" for b, o, _ in BOX_CASES])
def test_backend_matches_reference_with_boxes(bin_reference, backend, options, collision):
    ref_q, ref_qd = bin_reference
    model, state = _bin_cube(collision)
    Solver(model, backend=backend, **options).simulate(state, model.control(), frames=BIN_SUBSTEPS // 100)
    assert np.linalg.norm(state.positions()[0] - ref_q) / np.linalg.norm(ref_q) <= 1e-5
    assert np.linalg.norm(state.velocities()[0] - ref_qd) / np.linalg.norm(ref_qd) <= 1e-4


def test_pinned_particle_inside_a_box_stays_where_it_is():
    b = SpringMassBuilder()
    b.add_particles([[0.01, 0.0, 0.05], [0.3, 0.0, 0.05]], pinned=np.array([True, False]))
    model = b.finalize("cpu", params=SimParams(boxes=(BLOCK,), substeps=50))
    state = model.state()
    state.set_velocities([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    Solver(model, mode="eager").simulate(state, model.control(), frames=2)
    np.testing.assert_array_equal(state.positions()[0, 0], np.float32([0.01, 0.0, 0.05]))


def test_paths_without_boxes_refuse_them():
    """Taichi's lanes mode and the identification tape have no boxes: they say so, naming SimParams.boxes."""
    model, _ = _particles([[0.0, 0.0, 0.3]], np.zeros((1, 3)), boxes=(BLOCK,))
    refusal = r"^taichi mode='lanes' does not run box obstacles \(SimParams\.boxes holds 1\)"
    with pytest.raises(ValueError, match=refusal):
        Solver(model, backend="taichi", mode="lanes")
    from physflow.sim.identify.tape import FrameTape

    with pytest.raises(ValueError, match=r"FrameTape \(identification\) does not run box obstacles \(SimParams\.boxes"):
        FrameTape(model, model.control(), np.zeros(0))


def test_box_params_are_validated_and_normalised():
    p = SimParams(boxes=[[[0, 0, 1], [0.5, 0.25, 1]]])
    assert p.boxes == (((0.0, 0.0, 1.0), (0.5, 0.25, 1.0)),)
    lower, upper = p.box_bounds()
    np.testing.assert_array_equal(lower, [[-0.5, -0.25, 0.0]])
    np.testing.assert_array_equal(upper, [[0.5, 0.25, 2.0]])
    assert SimParams().boxes == () and SimParams().box_bounds()[0].shape == (0, 3)
    cases = [
        ((BLOCK, ((0, 0, 0), (0.1, 0.0, 0.1))), r"SimParams.boxes\[1\] = .* must have finite half extents > 0"),
        ((((0, 0, 0), (0.1, -0.2, 0.1)),), r"SimParams.boxes\[0\] = .*-0.2.* must have finite half extents > 0"),
        ((((0, 0, 0), (0.1, 0.1)),), r"SimParams.boxes\[0\] = .* must be \(\(cx, cy, cz\), \(hx, hy, hz\)\)"),
        ((((0, float("nan"), 0), (0.1, 0.1, 0.1)),), r"SimParams.boxes\[0\] = .* of finite numbers"),
        ((BLOCK, BLOCK, "box"), r"SimParams.boxes\[2\] = 'box' must be"),
        (3.0, r"SimParams.boxes = 3.0 must be a tuple"),
    ]
    for boxes, message in cases:
        with pytest.raises(ValueError, match=message):
            SimParams(boxes=boxes)


@pytest.mark.parametrize("backend, mode", [("warp", "fused"), ("taichi", "gather")])
def test_boxes_set_after_the_solver_is_built_take_effect(backend, mode):
    """The params may be replaced between frames (identification does): a box added then catches the
    falling particle, and the box raised by 2 cm (same count: refilled in place) lifts it along."""
    model, state = _particles([[0.01, 0.0, 0.15]], np.zeros((1, 3)), ground_elasticity=0.0, substeps=500)
    solver = Solver(model, backend=backend, mode=mode)
    model.params = model.params.replace(boxes=(BLOCK,))  # top at z = 0.1
    solver.simulate(state, model.control(), frames=8)  # 0.2 s: lands after 0.1 s
    assert state.positions()[0, 0, 2] == pytest.approx(0.1, abs=1e-4)
    model.params = model.params.replace(boxes=(((0.0, 0.0, 0.06), (0.05, 0.05, 0.06)),))  # top at z = 0.12
    solver.simulate(state, model.control(), frames=2)
    assert state.positions()[0, 0, 2] == pytest.approx(0.12, abs=1e-4)
