"""The rigid and articulated executor: Kabsch poses from the flow, antipodal grasps, IK and
collision-aware CasADi trajectory optimisation (``RigidExecutor``), and the end-effector
variant (``EeExecutor``) whose targets a TCP controller tracks."""
