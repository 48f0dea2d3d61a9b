"""execute_plan's settle phase: fixed length, or until the released object is at rest (capped)."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from physflow.plan.types import Plan, PlanSegment
from physflow.run.joint_plan import execute_plan


class _FakeEnv:
    """Two arm joints that reach their targets at once; a released object that stops after
    ``rest_after`` steps of the settle phase. Counts steps and the targets sent."""

    def __init__(self, rest_after: int):
        self.control_mode = "pd_joint_pos"
        self.steps, self.rest_after, self.plan_steps = 0, rest_after, 0
        self.qpos = np.zeros(2)
        arm = SimpleNamespace(joints=[SimpleNamespace(name="j1"), SimpleNamespace(name="j2")],
                              config=SimpleNamespace(lower=-3.0, upper=3.0, normalize_action=False))
        self.agent = SimpleNamespace(controller=SimpleNamespace(controllers={"arm": arm}),
                                     robot=SimpleNamespace(get_qpos=lambda: torch.tensor(self.qpos)[None]))
        self.unwrapped = self

    def robot_description(self):
        return SimpleNamespace(gripper_joint_names=(), qpos_joint_names=("j1", "j2"),
                               gripper_open=0.04, gripper_closed=0.0)

    def step(self, action):
        self.qpos = action[0].numpy().astype(float)
        self.steps += 1

    def at_rest(self) -> bool:
        return self.steps - self.plan_steps >= self.rest_after

    def evaluate(self):
        return {"success": torch.tensor([self.at_rest()])}


def _plan(n: int = 5) -> Plan:
    q = np.linspace([0.0, 0.0], [0.5, -0.5], n)
    return Plan("fake", ["j1", "j2"], [PlanSegment("move", q, np.zeros(n, bool))], None, np.eye(4)[None],
                np.eye(4)[None])


@pytest.mark.parametrize("rest_after, expected_settle", [(3, 10), (25, 25), (500, 30)])
def test_settle_runs_at_least_settle_steps_and_until_at_rest_up_to_the_cap(rest_after, expected_settle):
    env = _FakeEnv(rest_after)
    env.plan_steps = 5
    out = execute_plan(env, _plan(5), settle_steps=10, at_rest=env.at_rest, max_settle_steps=30)
    assert out.steps == 5 + expected_settle
    assert out.success == (rest_after <= expected_settle)
    assert out.max_joint_error == pytest.approx(0.0, abs=1e-6)  # the fake arm reaches every target


def test_settle_without_rest_check_is_fixed_length():
    env = _FakeEnv(rest_after=500)
    assert execute_plan(env, _plan(5), settle_steps=7).steps == 12
