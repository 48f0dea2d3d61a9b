"""The first look's pose (``physflow.run.look_pose``): from the robot's kinematics and the camera's
calibration alone it takes the arm out of the camera's view of the table, by a path that only
rises; the run takes it where the camera sees the robot."""

import numpy as np
import pytest

from physflow.robots import robot_description

W, H, FOV = 320, 240, 0.9  # the task configs' sensor camera: 320 x 240 px, vertical fov [rad]


def _camera(eye, target):
    """(K (3, 3), OpenCV world_to_cam (4, 4)) of a pinhole camera at ``eye`` looking at ``target``."""
    from physflow.tasks.rope_sensors import DepthSensor

    sensor = DepthSensor(tuple(eye), tuple(target), width=W, height=H, fov_deg=float(np.rad2deg(FOV)))
    K = np.array([[sensor.focal, 0, W / 2], [0, sensor.focal, H / 2], [0, 0, 1.0]])
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3], cam_to_world[:3, 3] = sensor.rotation(), eye
    return K, np.linalg.inv(cam_to_world)


def _table_pixels(K, world_to_cam, layout):
    """(H, W) bool: the pixels whose ray meets the table top (z = 0) within the table's extent."""
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    cam_to_world = np.linalg.inv(world_to_cam)
    rays = rays @ cam_to_world[:3, :3].T
    eye = cam_to_world[:3, 3]
    t = -eye[2] / rays[..., 2]
    hit = eye + t[..., None] * rays
    x0, x1 = layout.table_x
    return (t > 0) & (hit[..., 0] > x0) & (hit[..., 0] < x1) & (np.abs(hit[..., 1]) < layout.table_half_y)


def _cameras():
    from physflow.tasks.hang_mug import HangMugEnv
    from physflow.tasks.insert_block import InsertBlockEnv
    from physflow.tasks.scene_base import SENSOR_EYE, SENSOR_TARGET
    from physflow.tasks.water_plant import WaterPlantEnv

    return {"default": (SENSOR_EYE, SENSOR_TARGET),
            **{cls.__name__: (cls.SENSOR_EYE, cls.SENSOR_TARGET)
               for cls in (InsertBlockEnv, WaterPlantEnv, HangMugEnv)}}


def _base(robot):
    from physflow.tasks.scene_base import LAYOUTS

    base = np.eye(4)
    base[:3, 3] = LAYOUTS[robot].robot_xyz
    return base


@pytest.mark.parametrize("camera", ["default", "InsertBlockEnv", "WaterPlantEnv",
                                    "HangMugEnv"])
def test_the_look_pose_clears_the_pandas_arm_from_the_table(camera):
    from physflow.run.look_pose import LookPoseChooser
    from physflow.run.self_mask import RobotSelfMask
    from physflow.tasks.scene_base import LAYOUTS

    desc = robot_description("panda")
    K, world_to_cam = _camera(*_cameras()[camera])
    base = _base("panda")
    look = LookPoseChooser(desc).choose(desc.home_qpos, base, K, world_to_cam, (H, W))
    table = _table_pixels(K, world_to_cam, LAYOUTS["panda"])
    mask_of = RobotSelfMask(desc.urdf_path, dilate_px=3)  # the run's margin

    def covered(qpos):  # share of the table's pixels the robot hides
        return (mask_of.mask(dict(zip(desc.qpos_joint_names, qpos)), base, K, world_to_cam, (H, W)) & table).sum() \
            / table.sum()

    assert look.turn is not None and look.robot_share < look.start_share
    assert covered(desc.home_qpos) > 0.05  # at home the arm stands in the camera's view of the table
    assert covered(look.qpos) < 0.025  # at the look pose only the base's foot on the table's edge is left
    assert covered(look.qpos) < covered(desc.home_qpos) / 3


def test_spots_look_pose_folds_the_arm_out_of_view():
    from physflow.run.look_pose import LookPoseChooser

    desc = robot_description("spot_arm")
    K, world_to_cam = _camera(*_cameras()["default"])
    chooser = LookPoseChooser(desc)
    look = chooser.choose(desc.home_qpos, _base("spot_arm"), K, world_to_cam, (H, W))
    arm = [desc.qpos_joint_names.index(n) for n in desc.arm_joint_names]
    assert np.allclose(look.qpos[arm][1:], desc.retract_qpos[arm][1:])  # folded on the body
    assert look.robot_share < look.start_share - 0.01  # the body stays, the arm's pixels go
    base = [desc.qpos_joint_names.index(n) for n in desc.base_joint_names]
    assert np.array_equal(look.qpos[base], desc.home_qpos[base])  # the base does not move


def test_a_path_that_lowers_the_arm_is_refused():
    from physflow.run.look_pose import LookPoseChooser

    desc = robot_description("panda")
    chooser = LookPoseChooser(desc)
    base = _base("panda")
    home = desc.home_qpos
    lean = home.copy()
    lean[1] += 0.8  # the shoulder leans forward: the hand goes down toward the table
    assert chooser.lowest_arm_point(lean, base) < chooser.lowest_arm_point(home, base) - 0.05
    assert not chooser.rises(home, lean, base)
    assert chooser.rises(home, desc.retract_qpos, base)
    # a robot whose "retract" leans forward: each of its turns would show less arm than home does
    # from the default camera, yet none is taken, as each path lowers the arm
    from dataclasses import replace

    leaning = LookPoseChooser(replace(desc, retract_qpos=lean))
    K, world_to_cam = _camera(*_cameras()["default"])
    shares = [leaning.robot_share(q, base, K, world_to_cam, (H, W)) for _, q in leaning.candidates(home)]
    assert min(shares[1:]) < shares[0] - 0.01
    look = leaning.choose(home, base, K, world_to_cam, (H, W))
    assert look.turn is None and np.array_equal(look.qpos, home)


def test_which_runs_take_the_look_pose():
    from physflow.run.config import validate_config, ConfigError
    from physflow.run.look_pose import look_pose_wanted
    from physflow.run.oracle import Truths

    def wanted(data):
        cfg = validate_config(data)
        return look_pose_wanted(cfg, Truths.from_config(cfg))

    mug = {"task": "PhysflowHangMug-v1", "robot": "panda"}
    assert wanted(mug)  # perceived by default: the robot in view
    assert not wanted(mug | {"oracle": {"robot_hidden": True}})  # hidden from the camera: no need
    assert not wanted(mug | {"rigid": {"look_pose": False}})
    assert wanted(mug | {"oracle": {"robot_hidden": True}, "rigid": {"look_pose": True}})
    assert wanted({"task": "PhysflowPlaceCup-v1", "robot": "spot_arm"})  # perceived by default
    assert wanted({"task": "PhysflowOpenDrawer-v1", "robot": "panda"})
    assert not wanted({"task": "PhysflowStraightenRope-v1", "oracle": {"robot_hidden": False}})
    with pytest.raises(ConfigError, match="rigid.look_pose: applies only with rigid.executor: trajopt"):
        validate_config(mug | {"rigid": {"executor": "ee", "look_pose": True}})


@pytest.mark.slow
def test_the_run_moves_to_the_look_pose_and_its_camera_sees_no_arm_over_the_table():
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401
    from physflow.run.look_pose import take_look_pose
    from physflow.run.observe import robot_qpos
    from physflow.run.oracle import TRUTHS, Truths
    from physflow.run.robot_camera import RobotCamera
    from physflow.tasks.camera import camera_calibration, read_camera

    env = gym.make("PhysflowInsertBlock-v1", robot_uids="panda", obs_mode="rgb+depth+segmentation",
                   reward_mode="none", control_mode="pd_joint_pos", sensor_configs=dict(width=W, height=H))
    try:
        env.reset(seed=0)
        u = env.unwrapped
        camera = RobotCamera(u, Truths(dict.fromkeys(TRUTHS, False)))
        frame = read_camera(u)
        K, world_to_cam, shape = camera_calibration(u)
        assert shape == (H, W) and np.allclose(K, frame.K) and np.allclose(world_to_cam, frame.world_to_cam)
        before = camera.observe().robot.mean()
        look = take_look_pose(env)
        assert look.joint_error < 0.05 and np.allclose(robot_qpos(u), look.qpos, atol=0.05)
        after = camera.observe()
        assert before > 0.08 and after.robot.mean() < 0.01  # the arm's pixels are gone from the image
        assert np.isclose(after.robot.mean(), look.robot_share, atol=0.01)
    finally:
        env.close()
