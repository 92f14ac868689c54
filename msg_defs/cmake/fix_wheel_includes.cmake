# Rewrite include paths that the PyPI ROS 2 wheels export from their build machine.
#
# The wheels' `<pkg>__rosidl_generator_py` imported targets list the build
# machine's Python and NumPy include directories (under /opt/python/...), which
# do not exist here, so CMake's generate step fails. Replace every such entry
# with this interpreter's include directories. A /opt/ros install exports no
# such paths, so there the function changes nothing.
function(ros2_pilco_fix_wheel_includes)
  get_property(imported DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  set(good_dirs "")
  foreach(target IN LISTS imported)
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT dirs)
      continue()
    endif()
    set(fixed "")
    set(changed FALSE)
    foreach(dir IN LISTS dirs)
      if(dir MATCHES "^/opt/python/")
        set(changed TRUE)
      else()
        list(APPEND fixed "${dir}")
      endif()
    endforeach()
    if(changed)
      if(NOT good_dirs)
        find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
        set(good_dirs ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      endif()
      list(APPEND fixed ${good_dirs})
      list(REMOVE_DUPLICATES fixed)
      set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${fixed}")
    endif()
  endforeach()
endfunction()
