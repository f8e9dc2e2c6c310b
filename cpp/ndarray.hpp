// What the bindings share: the numpy arrays they take (`In`, read as an Eigen vector by `vec`)
// and the views they return of the C++ memory (`view`: no copy, kept alive by the object that
// owns the memory).
#pragma once

#include <Eigen/Core>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

namespace uvms_nb {

namespace nb = nanobind;

using In = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using View = nb::ndarray<nb::numpy, double>;

inline Eigen::Map<const Eigen::VectorXd> vec(const In &a) {
  return {a.data(), Eigen::Index(a.size())};
}

inline View view(double *data, std::size_t rows, nb::handle owner) {
  return View(data, {rows}, owner);
}

inline View view(double *data, std::size_t rows, std::size_t cols, nb::handle owner) {
  return View(data, {rows, cols}, owner);
}

}  // namespace uvms_nb
