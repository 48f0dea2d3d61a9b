# insert the block into the slot with the panda. Keys and defaults: physflow/run/config.py.
task: PhysflowInsertBlock-v1
robot: panda
seed: 0
output_dir: out/runs
camera: {width: 640, height: 480}
flow:
  candidates: 3
  implausible: [wrong_way]
  frame_count: 61
  fps: 24.0
  track_grid: 32
rigid:
  # the block's last frames: drifted tracks dropped, only a translation while it sinks into the hole
  pose_noise_factor: 2.5
  pose_hold_rotation_below: 0.6
  replan_after_grasp: true   # the jaws push the block a few mm
  checkpoint_at: 0.75        # above the hole: look at the held block, correct the descent
execution: {video: true, video_size: 256, video_every: 2, video_fps: 10.0}
