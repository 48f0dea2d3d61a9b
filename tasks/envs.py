"""Importing this module registers every physflow task env (and the Spot agent) with ManiSkill."""

import importlib

from physflow.tasks import TASK_MODULES

for _module in TASK_MODULES.values():
    importlib.import_module(f"physflow.tasks.{_module}")
