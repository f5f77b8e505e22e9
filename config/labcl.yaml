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

    tracking:                    # tracks/* topics: junctions and slots with stable IDs across frames
      enabled: true              # false: no tracks/* messages, the tracks cleared
      motion_source: auto        # auto (odom while it covers the images, else the images), odometry, image, none
      candidate_threshold: 0.98  # junctions from this score feed the tracker (decode.score_threshold confirms at once)
      confirm_hits: 3            # M: under the threshold a track needs M detections ...
      confirm_window: 5          # ... in the last N frames in view
      gate_m: 0.4                # association gate: distance (m) ...
      gate_angle: 0.7            # ... and direction (rad)
      coast_s: 1.0               # a track missed in view is kept this long (s), shown while it holds M of N
      out_of_view_s: 20.0        # a track out of view is kept this long (s) ...
      out_of_view_m: 12.0        # ... within this distance of the car (m)
      correction_m: 0.6          # the raw junctions correct the ego-motion by up to this shift (m); 0: never
      measurement_sigma_m: 0.06  # position noise of one detection (m)
      drift_per_m: 0.1           # ego-motion drift: track uncertainty growth per metre driven
      unknown_motion_s: 0.5      # without ego-motion, carry the tracks on the last velocity this long, then reset
      odometry_max_age_s: 0.25   # odometry older than the image by more than this does not cover it (s)
      max_speed_m_s: 15.0        # odometry faster than this is a jump (a reset): new history
      max_yaw_rate: 2.0          # rad/s, likewise
      image_min_confidence: 0.3  # image motion below this confidence is unknown
      output_frame: vehicle      # vehicle (frame_id at the image stamp) or odometry (the odom's frame_id)
      publish_tentative: false   # publish unconfirmed tracks too (state 0)
      keep_on_deactivate: false  # lifecycle node: keep the tracks on deactivate
