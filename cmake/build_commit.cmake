# vesph_build_commit(OUT SOURCE_DIR): the commit a build of SOURCE_DIR is made from, for
# vesph/_build.py: VESPH_COMMIT where set (a copied tree without .git, as on the GPU
# machine: the caller vouches for it), else git's short HEAD ("+dirty" with uncommitted
# changes) where SOURCE_DIR is a checkout's top folder, else "unknown" (a tarball, no git,
# or a vesph tarball unpacked inside another project's checkout, whose HEAD is not vesph's).
# `cmake -DSOURCE_DIR=... -P build_commit.cmake` prints it (tests/test_build.py).
function(vesph_build_commit out source_dir)
  set(commit "$ENV{VESPH_COMMIT}")
  find_package(Git QUIET)
  if(commit STREQUAL "" AND GIT_FOUND)
    execute_process(COMMAND ${GIT_EXECUTABLE} rev-parse --show-toplevel --short HEAD
                    WORKING_DIRECTORY "${source_dir}" RESULT_VARIABLE rc OUTPUT_VARIABLE lines
                    OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
    string(REPLACE "\n" ";" lines "${lines}")
    list(LENGTH lines n)
    if(rc EQUAL 0 AND n EQUAL 2)
      list(GET lines 0 top)
      list(GET lines 1 head)
      get_filename_component(top "${top}" REALPATH)
      get_filename_component(src "${source_dir}" REALPATH)
      execute_process(COMMAND ${GIT_EXECUTABLE} status --porcelain --untracked-files=no
                      WORKING_DIRECTORY "${source_dir}" RESULT_VARIABLE status_rc
                      OUTPUT_VARIABLE dirty OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
      if(top STREQUAL src AND status_rc EQUAL 0)
        set(commit "${head}")
        if(NOT dirty STREQUAL "")
          string(APPEND commit "+dirty")
        endif()
      endif()
    endif()
  endif()
  if(commit STREQUAL "")
    set(commit "unknown")
  endif()
  set(${out} "${commit}" PARENT_SCOPE)
endfunction()

if(CMAKE_SCRIPT_MODE_FILE STREQUAL CMAKE_CURRENT_LIST_FILE)
  vesph_build_commit(commit "${SOURCE_DIR}")
  message("${commit}")
endif()
