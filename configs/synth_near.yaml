# synth-kitti scenes of a street lined with near parked cars, many of them cut by the image
# edge or hidden behind one another: the held-out frames of truncated and occluded cars
# (benchmarks/bench_accuracy.py --scene near). Only what differs from configs/synth_kitti.yaml.
scene:
  min_distance: 3.0
  parked_fraction: 0.8
