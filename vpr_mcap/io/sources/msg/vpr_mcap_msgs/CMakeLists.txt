# Build in a colcon workspace (copy this folder into its src/): colcon build --packages-select vpr_mcap_msgs
cmake_minimum_required(VERSION 3.8)
project(vpr_mcap_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/StageFeatures.msg"
  "msg/PairFeatures.msg"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
