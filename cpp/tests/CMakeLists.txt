add_executable(asgpose_test_core test_core.cpp)
target_link_libraries(asgpose_test_core PRIVATE asgpose)
add_test(NAME core COMMAND asgpose_test_core WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})

# CLI smoke tests that need neither Python nor a pose model: one-line errors.
add_test(NAME cli_missing_input COMMAND asgpose-cli video /nonexistent/in.mp4 --out x.csv)
set_tests_properties(cli_missing_input PROPERTIES PASS_REGULAR_EXPRESSION "error: input not found")
add_test(NAME cli_bad_url COMMAND asgpose-cli video ftp://host/in.mp4 --out x.csv)
set_tests_properties(cli_bad_url PROPERTIES PASS_REGULAR_EXPRESSION "unsupported URL scheme")
add_test(NAME cli_usage COMMAND asgpose-cli vidoe in.mp4)
set_tests_properties(cli_usage PROPERTIES PASS_REGULAR_EXPRESSION "expected the command 'video'")
add_test(NAME cli_config COMMAND asgpose-cli config)
set_tests_properties(cli_config PROPERTIES PASS_REGULAR_EXPRESSION "crop.DETECTION_SCALE=")

add_executable(asgpose_geometry_io geometry_io.cpp)
target_link_libraries(asgpose_geometry_io PRIVATE asgpose)

add_executable(asgpose_confidence_io confidence_io.cpp)
target_link_libraries(asgpose_confidence_io PRIVATE asgpose)

# Parity with the Python runtime: tests/test_cpp_parity.py run against this build. Needs a
# Python with numpy, onnx, onnxruntime and the project installed (the repo's .venv by default);
# pytest skips (exit 5 is not produced: a skip-only run exits 0) when data or asgapp are absent.
set(ASGPOSE_PYTHON "${CMAKE_CURRENT_SOURCE_DIR}/../../.venv/bin/python" CACHE FILEPATH
    "Python used by the parity test")
if(EXISTS "${ASGPOSE_PYTHON}")
  add_test(NAME python_parity
    COMMAND ${ASGPOSE_PYTHON} -m pytest -q -p no:cacheprovider -rs
            ${CMAKE_CURRENT_SOURCE_DIR}/../../tests/test_cpp_parity.py
    WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/../..)
  set_tests_properties(python_parity PROPERTIES
    ENVIRONMENT "ASGPOSE_CPP_BUILD=${CMAKE_BINARY_DIR}" TIMEOUT 900)
else()
  message(STATUS "asgpose: no Python at ASGPOSE_PYTHON=${ASGPOSE_PYTHON}; parity test not added")
endif()

add_executable(asgpose_probe probe.cpp)
target_link_libraries(asgpose_probe PRIVATE asgpose opencv_videoio)

add_executable(asgpose_bench_model bench_model.cpp)
target_link_libraries(asgpose_bench_model PRIVATE asgpose opencv_dnn)

if(NOT ASGPOSE_SANITIZE)  # it replaces malloc, as ASan does
  add_executable(asgpose_alloc_probe alloc_probe.cpp)
  target_link_libraries(asgpose_alloc_probe PRIVATE asgpose opencv_videoio)
endif()
