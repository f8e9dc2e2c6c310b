# The compiled core (uvmsd.model._core): C++17, nanobind, Pinocchio and Eigen headers from the
# libpinocchio / cmeel-eigen wheels (header-only use: nothing of Pinocchio is linked, so the
# module does not depend on the runtime's Pinocchio binaries).
cmake_minimum_required(VERSION 3.18...3.31)
project(uvmsd_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
option(UVMSD_NATIVE "Tune for this machine's CPU (-march=native; not for shipped builds)" OFF)

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module
             OPTIONAL_COMPONENTS Development.SABIModule)
find_package(nanobind CONFIG REQUIRED)

# the cmeel prefix(es) of the build environment: Pinocchio, Eigen (eigen3/) and Boost headers
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE
  ERROR_QUIET COMMAND_ERROR_IS_FATAL ANY)
string(REPLACE ":" ";" CMEEL_PREFIX "${CMEEL_PREFIX}")
list(TRANSFORM CMEEL_PREFIX APPEND "/include" OUTPUT_VARIABLE CMEEL_INCLUDE)
find_path(PINOCCHIO_INCLUDE_DIR pinocchio/multibody.hpp HINTS ${CMEEL_INCLUDE} REQUIRED)
find_path(EIGEN_INCLUDE_DIR Eigen/Core HINTS ${CMEEL_INCLUDE} PATH_SUFFIXES eigen3 REQUIRED)
find_path(BOOST_INCLUDE_DIR boost/variant.hpp HINTS ${CMEEL_INCLUDE} REQUIRED)

nanobind_add_module(_core NB_STATIC NOMINSIZE cpp/bindings.cpp cpp/model.cpp cpp/plant.cpp
  cpp/laws.cpp cpp/motion.cpp cpp/control.cpp cpp/estimator.cpp cpp/step.cpp
  cpp/control_bindings.cpp cpp/sim.cpp cpp/sim_bindings.cpp)
target_include_directories(_core SYSTEM PRIVATE
  ${PINOCCHIO_INCLUDE_DIR} ${EIGEN_INCLUDE_DIR} ${BOOST_INCLUDE_DIR})
# what Pinocchio's own CMake package defines for its users
target_compile_definitions(_core PRIVATE
  BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS BOOST_MPL_LIMIT_LIST_SIZE=30
  BOOST_MPL_LIMIT_VECTOR_SIZE=30 BOOST_FUSION_INVOKE_MAX_ARITY=12)
if(UVMSD_NATIVE)
  target_compile_options(_core PRIVATE -march=native)
endif()

install(TARGETS _core LIBRARY DESTINATION uvmsd/model)
