cmake_minimum_required(VERSION 3.8)
project(unicontact_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ErrorCode.msg"
  "msg/Contact.msg"
  "msg/ContactSet.msg"
  "msg/ContactRegion.msg"
  "msg/SegmentedObject.msg"
  "msg/RegionSet.msg"
  "srv/SynthesizeContacts.srv"
  "srv/SegmentObject.srv"
  "srv/ProposeContacts.srv"
  "srv/RefineContacts.srv"
  "srv/SolveContactIK.srv"
  "action/ExecuteContacts.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs sensor_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
