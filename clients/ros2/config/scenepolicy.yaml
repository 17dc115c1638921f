# Parameters of the scenepolicy node (every field of BridgeConfig in scenepolicy_ros2/bridge.py).
# The API key is not a parameter: it is read from the environment variable named by api_key_env,
# or from api_key_file.
scenepolicy:
  ros__parameters:
    service_url: "http://127.0.0.1:8000"
    robot_id: "robot"
    api_key_env: "SCENEPOLICY_API_KEY"
    api_key_file: ""
    image_topic: "camera/image_raw/compressed"
    image_transport: "compressed"     # "raw" for a sensor_msgs/Image topic (e.g. camera/image_raw)
    jpeg_quality: 90                  # raw frames are encoded to JPEG once, at this quality, before upload
    image_qos: "sensor_data"          # best effort, as cameras publish; "reliable" for a reliable-only publisher
    image_qos_depth: 5
    trigger_topic: "scenepolicy/label_node"
    trigger_service: "scenepolicy/label"
    labels_topic: "scenepolicy/labels"
    label_frame_id: "base_link"
    label_info_topic: "scenepolicy/label_info"
    map_topic: "scenepolicy/map"
    details_topic: "scenepolicy/label_details"
    map_frame: "map"
    base_frame: "base_link"
    tf_timeout_s: 0.2
    odom_topic: "odom"
    health_period_s: 10.0
    turn: "spin"
    spin_action: "spin"
    turn_callback: ""
    max_angular_speed: 0.5
    turn_back: true
    frame_timeout_s: 3.0
    settle_s: 0.2
    request_timeout_s: 10.0
    retries: 3
    unknown_below: 0.0                # label a node "unknown" when the service's confidence is under this (0 = off)
