# Marker tracker of the vision computer: ros2 run pprobot_vision tracker_node --ros-args
#   --params-file config/vision.yaml
# (it may be given together with config/rig.yaml: the tracker ignores the rig's values).
# The tracker values suit the plant's renderer (disc of radius 2.5 px, 210 grey levels above a
# background of 20, noise and blur of about 1) and a real camera imaging a bright marker of
# radius up to about 10 px. Each value: [unit]; pprobot_vision.tracker documents the algorithm.
/**/tracker:
  ros__parameters:
    # detection
    threshold_fraction: 0.5        # [-] blob threshold = background + 0.5 (peak - background)
    min_contrast: 40.0             # [grey levels] peak - background below this: blank frame
    saturation_level: 250          # [grey levels] a pixel at or above it is saturated
    min_area_px: 4                 # [pixels] smaller bright regions are specks, ignored
    max_area_px: 400               # [pixels] larger blob (or more saturated pixels): rejected
    # tracking
    roi_half_size_px: 10           # [px] search window half side around the prediction; 0 = whole frame
    # sub-pixel centre (intensity-weighted moments)
    weight_floor_fraction: 0.05    # [-] pixels below background + 0.05 (peak - background) weigh 0
    margin_px: 2                   # [px] moments over the blob's bounding box grown by this
    # node
    diagnostics_period_s: 1.0      # [s] /diagnostics publication period
    warn_throttle_s: 5.0           # [s] smallest interval between two warnings of one kind
    executor: events               # [-] events (rclpy.experimental.EventsExecutor) or single_threaded
