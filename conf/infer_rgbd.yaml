# python infer_rgbd.py [group=option ...] [key=value ...]   (docs/mapping.md)
# No arguments: the default synthetic survey (rendered on first use), the training run's
# checkpoint if one exists (else ground-truth labels, with a warning), the sequence's poses.
# Group rgbd (synthetic | sevenscenes | redwood) picks the input; poses.source=odometry or orbslam3 tracks.
defaults:
  - _self_                  # first: an rgbd group may set poses.* for its sensor
  - rgbd: synthetic
  - override hydra/job_logging: stdout
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

poses:
  source: auto              # auto = given if the sequence has a trajectory, else odometry; or given | odometry | orbslam3
  keyframe_translation: 0.10       # m of camera motion that makes a keyframe (every pose source)
  keyframe_rotation: 10.0          # degrees of camera rotation that make a keyframe
  odometry_scale: 2                # odometry: images shrunk by this factor before registration
  odometry_max_depth: 4.0          # odometry: m, farther depth not used
  odometry_depth_diff: 0.07        # odometry: m, Open3D's bound on the depth difference of a correspondence
  odometry_term: hybrid     # hybrid (photometric + geometric) | color (photometric only; rgbd=synthetic)
  odometry_max_jump: 0.1    # m per frame from the constant-velocity guess; a registration beyond it is replaced by the guess
  odometry_max_jump_rotation: 5.0   # degrees per frame, likewise
  odometry_loop_closure: true       # odometry: loop closure in a pose graph (RESULTS.md 'Built-in odometry: loop closure')
  odometry_loop_radius: 1.5         # m between estimated camera centres of a loop candidate
  odometry_loop_max_candidates: 3   # loop registrations tried per keyframe
  odometry_loop_place_candidates: 2 # loops beyond the radius: earlier keyframes that look alike, tried per keyframe (mapping/places.py)
  odometry_loop_max_drift: 0.25     # m of drift such a loop may claim per m driven since the place; more is a look-alike place
  vocabulary: null          # orbslam3: DBoW2 text vocabulary; null = $PYORBSLAM3_VOCAB, then the package cache (python -m mapping.vocabulary builds one)
  orbslam_settings: null    # orbslam3: an ORB-SLAM3 1.0 settings file; null = written from the sequence's intrinsics
  loop_closing: true        # orbslam3: ORB-SLAM3's loop closer; off crashed ORB-SLAM3 here, on can join identical beds (docs/experiments/2026-12-16-orbslam3.md)
  orbslam_retries: 1        # orbslam3: track again (at most this often) when no loop closed on a drive that came back (docs/mapping.md)

semantics:
  source: auto              # auto | labels | checkpoint | bundle | none
  checkpoint: null          # a train.py checkpoint folder (default: the latest of run_dir)
  bundle: null              # an export.py robot bundle folder (onnxruntime only)
  run_dir: outputs/train/segformer_b0   # training run whose checkpoint auto and checkpoint use
  device: cpu               # torch device of the checkpoint source
  precision: float32        # bundle: float32 (model.onnx) | int8 (model.int8.onnx, faster on CPUs with VNNI)

fusion:
  stride: 2                 # pixel stride of the back-projection
  min_depth: 0.3            # m; pixels nearer are not back-projected
  max_depth: 8.0            # m; pixels farther are not back-projected
  outlier_radius: 0.05      # m, the noise filter's neighbourhood
  rho: 4                    # noise filter: keep points with >= rho neighbours within outlier_radius
  outlier_method: voxel     # voxel (3x3x3 voxels of outlier_radius) | open3d (KD-tree, slower)
  voxel_size: 0.0           # m; > 0: points merged into weighted voxel means (0 = off)

align:
  ground: true              # RANSAC ground plane -> z = 0 (eq. 9-10)
  yaw: true                 # beds along y, paved path at small y
  ransac_threshold: 0.03    # m from the plane that counts as an inlier
  ransac_iterations: 500    # RANSAC draws of the ground plane
  sample_points: 1000000     # random points for the plane and the yaw fits
  level_keyframes: true     # lay each keyframe's paved path onto the drive's median path plane (tilt, height; docs/experiments/2026-12-24-keyframe-levelling.md)
  level_radius: 4.0         # m: the path points this near the camera fit its plane
  level_max_tilt_deg: 2.0   # a keyframe tilted more against the median is left as it is
  level_max_offset_m: 0.1   # ... or off in height by more
  level_max_path_tilt_deg: 0.75  # a median path plane tilted more against the ground is a pose error: levelled flat (docs/experiments/2026-12-24-path-tilt.md)
  level_headings: true      # turn each stretch of keyframes so that its beds run parallel to the median stretch's (heading; docs/experiments/2026-12-25-heading-errors.md)
  heading_keyframes: 40     # keyframes per stretch (half overlapping)
  heading_deadband_deg: 0.2 # a stretch's bed direction within this of the median's: no turn
  heading_max_deg: 2.0      # a stretch whose beds are turned more than this from the median's is left out (not a pose error)

raster:
  resolution: 0.05          # d0
  h0: 0.5                   # height band [-h0, h0]
  method: scores            # scores (running sums) | features (paper) | majority (slow baseline)
  weighting: across_beds    # across_beds (inverse variance of the across-bed position) | none (paper)
  depth_noise: 0.0033       # depth error std at 1 m, grows with depth^2 (D455: 2 % at 6 m)
  noise_floor: 0.005        # m, smallest position std a point is credited with
  geometry: true            # furrows as dips below their banks, poles as standing points (mapping/terrain.py)
  furrow_window: 0.6        # m across the beds; must exceed the widest furrow
  stand_height: 0.35        # m; points above it stand out of the ground (poles), crops stay below
  pole_points: 10           # standing points that make a cell a pole
  free_space: true          # with geometry: unseen cells the rays passed over half a furrow's depth below the beds beside them are furrow
  glimpse_share: 0.02       # with geometry: cells with fewer points than this share of the best-seen cell beside them count as unseen (0 = off)

online:
  enabled: false            # true: mapping.online.OnlineMapper, running per-cell sums, no cloud kept (docs/mapping.md, "Online mapper")
  align_distance: 3.0       # m driven before the map frame (ground, bed yaw) is fixed from the keyframes so far
  align_max_distance: 25.0  # m at most the frame waits for planting beds (tried again every align_distance); then fixed without bed yaw
  max_speed: 5.0            # m/s between fused keyframes; faster is a pose jump, skipped with a warning

output:
  dir: outputs/infer_rgbd   # output root; each run writes <dir>/<sequence>_<pose source>/
  clouds: true              # false: no PLY point clouds

viewer: none                # none | rerun: images, labels, cloud, trajectory, growing map to rerun (docs/mapping.md, "Live view")
rerun:
  recording: null           # .rrd file (open: rerun FILE); null = <output folder>/live.rrd unless spawn or connect
  spawn: false              # start a rerun viewer on this machine and stream to it
  connect: null             # URL of a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
  grid_every: 20            # keyframes between updates of the growing grid map
  cloud_points: 2000        # points of each keyframe's cloud logged
  image_scale: 4            # camera images and labels logged at 1/image_scale of the frame size

hydra:
  run:
    dir: outputs/infer_rgbd
  output_subdir: null
  job:
    chdir: false
