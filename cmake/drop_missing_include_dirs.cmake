# The PyPI wheels of the ROS message packages export the include directories of the machine
# that built them (/opt/python/...); drop the ones that do not exist here, so that the
# rosidl Python extensions of this workspace compile. The Python and NumPy headers of this
# interpreter are added by rosidl_generator_py itself. A no-op on a ROS install.
function(drop_missing_include_dirs)
  foreach(pkg IN LISTS ARGN)
    set(target "${pkg}::${pkg}__rosidl_generator_py")
    if(TARGET "${target}")
      get_target_property(dirs "${target}" INTERFACE_INCLUDE_DIRECTORIES)
      set(kept "")
      foreach(dir IN LISTS dirs)
        if(EXISTS "${dir}" OR dir MATCHES "^\\$<")
          list(APPEND kept "${dir}")
        endif()
      endforeach()
      set_target_properties("${target}" PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${kept}")
    endif()
  endforeach()
endfunction()
