# Injected into every CMake package of the workspace (CMAKE_PROJECT_INCLUDE, see the Makefile).
# The ROS wheels from PyPI export CMake targets (e.g. geometry_msgs__rosidl_generator_py) whose
# INTERFACE_INCLUDE_DIRECTORIES name the Python and NumPy headers of the manylinux machine that
# built them (/opt/python/cp311-cp311/...); CMake's generate step fails on those missing paths.
# Once the package's CMakeLists.txt has run, replace them on the imported targets with this
# machine's Python and NumPy headers. The wheels in the venv are left as they are.
function(_fadm_fix_wheel_includes)
  set(_prefix "^/opt/python/cp[0-9]+-cp[0-9]+[a-z]*/")
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    list(FILTER _dirs EXCLUDE REGEX "${_prefix}")
    get_target_property(_all ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs STREQUAL _all)
      if(NOT Python3_NumPy_FOUND)
        find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
      endif()
      list(APPEND _dirs ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_dirs}")
    endif()
  endforeach()
endfunction()
get_property(_fadm_deferred GLOBAL PROPERTY _FADM_FIX_WHEEL_INCLUDES)
if(NOT _fadm_deferred)
  set_property(GLOBAL PROPERTY _FADM_FIX_WHEEL_INCLUDES TRUE)
  cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _fadm_fix_wheel_includes)
endif()
