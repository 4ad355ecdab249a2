cmake_minimum_required(VERSION 3.8)
project(fadm_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
# Python is all that uses these interfaces: the C++ generators, registered by the packages found
# above, are left out (their code would be half of the build).
list(FILTER AMENT_EXTENSIONS_rosidl_generate_idl_interfaces EXCLUDE REGEX "^rosidl_(generator|typesupport)[a-z_]*_cpp:")

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ObjectPose.msg"
  "msg/ObjectPoses.msg"
  "msg/ObjectMotion.msg"
  "msg/ObjectMotions.msg"
  "msg/ObjectState.msg"
  "msg/ObjectStates.msg"
  "srv/AddObject.srv"
  "srv/RemoveObject.srv"
  DEPENDENCIES std_msgs)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
