"""The rigid and articulated executor: Kabsch poses from the flow, antipodal grasps, IK and
collision-aware Levenberg–Marquardt trajectory optimisation (``RigidExecutor``; the held object
in the collision model during the follow, ``held_object``; which obstacles each phase sees,
``phase_obstacles``; IPOPT on the same problem as the reference of benchmarks and tests,
``trajopt_reference``), and the end-effector variant (``EeExecutor``) whose targets a TCP
controller tracks."""
