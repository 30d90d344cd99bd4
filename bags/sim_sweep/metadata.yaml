rosbag2_bagfile_information:
  version: 9
  storage_identifier: "mcap"
  duration:
    nanoseconds: 95892000000
  starting_time:
    nanoseconds_since_epoch: 4353000000
  message_count: 67138
  topics_with_message_count:
    - topic_metadata:
        name: "/cam/joint_state"
        type: "sensor_msgs/msg/JointState"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: ""
      message_count: 9590
    - topic_metadata:
        name: "/damper/pressure"
        type: "sensor_msgs/msg/FluidPressure"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: ""
      message_count: 9592
    - topic_metadata:
        name: "/lvdt/base"
        type: "sensor_msgs/msg/JointState"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: ""
      message_count: 23977
    - topic_metadata:
        name: "/lvdt/sprung"
        type: "sensor_msgs/msg/JointState"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: ""
      message_count: 23977
    - topic_metadata:
        name: "/transmissibility/point"
        type: "std_msgs/msg/Float64MultiArray"
        serialization_format: "cdr"
        offered_qos_profiles:
          - history: "unknown"
            depth: 0
            reliability: "reliable"
            durability: "volatile"
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: "automatic"
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: ""
      message_count: 2
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - "sim_sweep_0.mcap"
  files:
    - path: "sim_sweep_0.mcap"
      starting_time:
        nanoseconds_since_epoch: 4353000000
      duration:
        nanoseconds: 95892000000
      message_count: 67138
  custom_data: null
  ros_distro: "jazzy"
