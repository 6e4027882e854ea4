"""RGB-D semantic mapping (paper section 2.2.3): frames -> semantic point cloud -> semantic grid map.

Modules, in the order the pipeline uses them: ``readers`` (RGB-D sequences in the TUM, 7-Scenes,
Open3D-log and rosbag layouts), ``semantics`` (ground-truth labels, a train.py checkpoint or the
ONNX robot bundle), ``odometry`` (built-in RGB-D odometry and trajectory errors), ``orbslam``
(ORB-SLAM3 RGB-D poses through the optional pyorbslam3) with ``vocabulary`` (its DBoW2
vocabulary: builder and lookup), ``geometry`` (back-projection, equation 7), ``cloud`` (keyframe
fusion, outlier removal, voxels, PLY), ``ground`` (RANSAC ground plane and bed yaw, equations
9-10), ``raster`` (equations 11-12 in the paper's, the running and the majority form),
``measure`` (section 3.2 measurements and map accuracy) and ``pipeline`` (the whole run behind
``infer_rgbd.py``).
"""
