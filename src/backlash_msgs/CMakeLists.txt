cmake_minimum_required(VERSION 3.16)
project(backlash_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# The PyPI wheels export their *__rosidl_generator_py targets with the include paths of the
# machine that built them (/opt/python/..., a numpy include dir that does not exist here):
# point them at this interpreter's Python and numpy headers instead.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
get_directory_property(_imported IMPORTED_TARGETS)
foreach(_t IN LISTS _imported)
  if(_t MATCHES "__rosidl_generator_py$")
    set_target_properties(${_t} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/GearState.msg"
  "msg/GearEvent.msg"
  "msg/GearEvents.msg"
  "msg/ControllerState.msg"
  "msg/ProfileHorizon.msg"
  "msg/RecordBatch.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
