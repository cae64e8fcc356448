cmake_minimum_required(VERSION 3.21)
project(ddpg_ros_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# The pip (PyPI) wheels of ROS 2 ship CMake exports that name include directories of the
# machine that built them (e.g. /opt/python/cp311-cp311/include/python3.11). CMake refuses
# to generate with a non-existent include directory on an imported target, so drop those
# entries. Under a normal ROS install (colcon, apt) every entry exists and nothing changes.
function(ddpg_ros_msgs_drop_missing_include_dirs)
  get_property(_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_kept "")
    foreach(_dir IN LISTS _dirs)
      # Generator expressions cannot be checked here; keep them.
      if(_dir MATCHES "^\\$<" OR EXISTS "${_dir}")
        list(APPEND _kept "${_dir}")
      endif()
    endforeach()
    if(NOT "${_kept}" STREQUAL "${_dirs}")
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endfunction()
ddpg_ros_msgs_drop_missing_include_dirs()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Observation.msg"
  "msg/Action.msg"
  "msg/Policy.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
