# @package input
# 7-Scenes redkitchen frames 0-299 with their KinectFusion poses (../shared/data).
sequence: ../shared/data/sevenscenes_redkitchen
trajectory: null
max_dt: 0.02
first: 0
last: -1
step: 1
