# labcl_node parameters, every one at its default.
#   ros2 run labcl_ros labcl_node --ros-args --params-file config/labcl.yaml -r image:=/camera/avm/image_raw
# Bag replay reads the same file: labcl_replay IN_BAG --out OUT_BAG --params config/labcl.yaml
# Floating-point parameters must be written with a decimal point (1.0, not 1): ROS types them.
labcl_node:
  ros__parameters:
    # Read only (fixed at start).
    model_path: ""               # checkpoint file; empty: the shipped labcl_ros/models/labcl_light_mixed.pt
    device: auto                 # auto, cpu, cuda or cuda:N
    require_device: false        # true: refuse to start without that device instead of using the CPU
    backend: auto                # auto (ONNX Runtime on the CPU, torch on CUDA), torch, or onnx
    compressed: false            # true: subscribe to image/compressed (JPEG or PNG)
    qos_reliability: auto        # auto (follow the image publisher), reliable or best_effort

    # Tunable at run time (ros2 param set /labcl_node NAME VALUE).
    frame_id: base_link          # frame of the published junctions, slots and debug image
    publish_debug_image: false   # publish debug_image (bgr8) with the detections drawn

    decode:
      score_threshold: 0.98       # junction confidence a grid cell needs (chosen for the shipped model)
      boundary: 0.06666666666666667  # drop junctions within this fraction of the image border (40 px of 600, where PS2.0 labels none)
      nms_distance: 0.0625       # merge junctions closer than this (fraction of the image)

    slots:                       # DMPR-PS slot rules; squared lengths in normalised image units
      perpendicular_min_sq: 0.044771278151623496
      perpendicular_max_sq: 0.1099427457599304
      parallel_min_sq: 0.15057789144568634
      parallel_max_sq: 0.44449496544202816
      third_point_dot: 0.8
      bridge_angle: 0.23597706424922374      # rad
      separator_angle: 0.42337349082331477   # rad
      slanted_angle: 0.2617993877991494      # rad (15 degrees)
      depth_perpendicular_m: 5.0
      depth_parallel_m: 2.2
      depth_slanted_m: 5.0

    geometry:                    # pixel -> output frame (REP 103: x forward = image up, y left)
      metres_per_pixel: 0.016666666666666666   # PS2.0: 10 m over 600 px
      origin_u: -1.0             # pixel column under the frame origin; negative: the image centre
      origin_v: -1.0             # pixel row under the frame origin; negative: the image centre
