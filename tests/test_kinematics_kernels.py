"""The compiled orientation and arm-angle kernels against the readable Python references."""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from rlfj.model.kinematics import VERTICAL
from rlfj.model.kinematics_kernels import arm_angle, rpy_rows

from .allocations import allocations_grow_with_calls
from .kinematics_reference import arm_angle as _arm_angle
from .kinematics_reference import rpy_rows as _rpy_rows


def test_rpy_kernel_equals_reference():
    rng = np.random.default_rng(0)
    n = 7
    for _ in range(50):
        R = Rotation.from_euler("ZYX", rng.uniform(-1.2, 1.2, 3)).as_matrix()
        Jw, Jwd, qd = rng.normal(size=(3, n)), rng.normal(size=(3, n)), rng.normal(size=n)
        rpy_ref, J_ref, Jd_ref = _rpy_rows(R, Jw, Jwd, qd)
        rpy, J, Jd = np.zeros(3), np.zeros((3, n)), np.zeros((3, n))
        rpy_rows(R, Jw, Jwd, qd, True, rpy, J, Jd)
        np.testing.assert_allclose(rpy, rpy_ref, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(J, J_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Jd, Jd_ref, rtol=1e-11, atol=1e-11)


def test_arm_angle_kernel_equals_reference():
    rng = np.random.default_rng(1)
    n = 7
    for _ in range(50):
        s, e, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        Js, Je, Jw = (rng.normal(size=(3, n)) for _ in range(3))
        Jsd, Jed, Jwd = (rng.normal(size=(3, n)) for _ in range(3))
        qd = rng.normal(size=n)
        psi_ref, row_ref, row_d_ref = _arm_angle(s, e, w, Js, Je, Jw, Jsd, Jed, Jwd, qd)
        row, row_d = np.zeros(n), np.zeros(n)
        psi = arm_angle(s, e, w, Js, Je, Jw, Jsd, Jed, Jwd, qd, VERTICAL, True, row, row_d)
        assert psi == psi_ref or abs(psi - psi_ref) < 1e-13
        np.testing.assert_allclose(row, row_ref, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(row_d, row_d_ref, rtol=1e-10, atol=1e-10)


def test_arm_angle_kernel_is_nan_where_undefined():
    n = 3
    z = np.zeros((3, n))
    row, row_d = np.zeros(n), np.zeros(n)
    p = np.array([0.0, 0.0, 1.0])
    psi = arm_angle(p, p, p, z, z, z, z, z, z, np.zeros(n), VERTICAL, True, row, row_d)
    assert np.isnan(psi) and np.isnan(row).all() and np.isnan(row_d).all()


def test_kernels_without_derivatives_give_the_rows_and_leave_the_derivative_rows_alone():
    rng = np.random.default_rng(2)
    n = 7
    for _ in range(20):
        R = Rotation.from_euler("ZYX", rng.uniform(-1.2, 1.2, 3)).as_matrix()
        Jw, Jwd, qd = rng.normal(size=(3, n)), rng.normal(size=(3, n)), rng.normal(size=n)
        rpy_ref, J_ref, _ = _rpy_rows(R, Jw, None, None)
        rpy, J, Jd = np.zeros(3), np.zeros((3, n)), np.full((3, n), 3.0)
        rpy_rows(R, Jw, Jwd, qd, False, rpy, J, Jd)
        np.testing.assert_allclose(rpy, rpy_ref, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(J, J_ref, rtol=1e-12, atol=1e-12)
        assert np.all(Jd == 3.0)

        s, e, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        Js, Je, Jw = (rng.normal(size=(3, n)) for _ in range(3))
        psi_ref, row_ref, _ = _arm_angle(s, e, w, Js, Je, Jw, None, None, None, None)
        row, row_d = np.zeros(n), np.full(n, 3.0)
        psi = arm_angle(s, e, w, Js, Je, Jw, Js, Je, Jw, qd, VERTICAL, False, row, row_d)
        assert psi == psi_ref or abs(psi - psi_ref) < 1e-13
        np.testing.assert_allclose(row, row_ref, rtol=1e-11, atol=1e-11)
        assert np.all(row_d == 3.0)


@njit(cache=False)
def _repeat(
    count, s, e, w, Js, Je, Jw, Jsd, Jed, Jwd, qd, v, r, rd, R, rpy, J, Jd
):  # pragma: no cover
    a = 0.0
    for _ in range(count):
        a += arm_angle(s, e, w, Js, Je, Jw, Jsd, Jed, Jwd, qd, v, True, r, rd)
        rpy_rows(R, Jw, Jwd, qd, True, rpy, J, Jd)
    return a


def test_kernels_allocate_nothing():
    rng = np.random.default_rng(3)
    n = 7
    R = Rotation.from_euler("ZYX", [0.3, -0.4, 1.0]).as_matrix()
    args = (
        *(rng.normal(size=3) for _ in range(3)),
        *(rng.normal(size=(3, n)) for _ in range(6)),
        rng.normal(size=n),
        VERTICAL,
        np.zeros(n),
        np.zeros(n),
        R,
        np.zeros(3),
        np.zeros((3, n)),
        np.zeros((3, n)),
    )
    once, many = allocations_grow_with_calls(_repeat, args)
    # the only allocations are the call's own (the arguments' wrappers), not per kernel call
    assert many == once
