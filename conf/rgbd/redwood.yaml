# @package input
# Open3D's five Redwood frames with trajectory.log (Open3D's own odometry, not ground truth).
sequence: ../shared/data/open3d_redwood/RGBD
trajectory: null
max_dt: 0.02
first: 0
last: -1
step: 1
