# Real KITTI frames with a depth network's dense map: only what differs from configs/fit.yaml
# (every config takes a LiDAR map as it is: ranging_share in fit.yaml). Real roads tilt and the
# rig pitches, so the road under the cars is fitted to each frame's near road instead of assumed
# level camera_height below (benchmarks/bench_road_plane.py, docs/method.md). Use it with real
# images and a depth network's maps; synth-kitti roads are level, so fit.yaml.
road_plane: fitted
# Even the fitted plane is not the real road far off, and a mask's rows read their depth off
# that plane while the road band beside a car reads the map's own road there; so real frames
# calibrate by the band alone (figures: benchmarks/bench_real_depths.py, RESULTS.md).
depth_calibration: road
