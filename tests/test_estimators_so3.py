"""SO(3) helpers: properties over random rotations."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from toa5g.estimators import quat_exp, quat_log, quat_mul, quat_normalize, quat_to_rot, rot_to_quat

vec3 = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_exp_log_roundtrip(phi):
    if np.linalg.norm(phi) >= np.pi:
        phi = phi / np.linalg.norm(phi) * (np.pi - 1e-3)
    assert np.allclose(quat_log(quat_exp(phi)), phi, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(vec3, vec3)
def test_matches_scipy_and_composes(a, b):
    qa, qb = quat_exp(a), quat_exp(b)
    ra, rb = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
    assert np.allclose(quat_to_rot(qa), ra.as_matrix(), atol=1e-12)
    assert np.allclose(quat_to_rot(quat_mul(qa, qb)), (ra * rb).as_matrix(), atol=1e-12)
    assert np.allclose(rot_to_quat(quat_to_rot(qa)), quat_normalize(qa), atol=1e-12)


def test_small_angles_are_exact():
    phi = np.array([1e-12, -2e-12, 3e-12])
    assert np.allclose(quat_log(quat_exp(phi)), phi, rtol=1e-6, atol=0)
    assert np.allclose(quat_to_rot(quat_exp(np.zeros(3))), np.eye(3))


@settings(max_examples=200, deadline=None)
@given(vec3, vec3)
def test_single_quaternion_fast_paths_match_the_stacked_ones(a, b):
    from toa5g.estimators._so3 import quat_mul_exp_single, quat_to_rot_single

    q = quat_exp(a)
    expected = quat_mul(q, quat_exp(b))
    assert np.allclose(quat_mul_exp_single(q, b), expected / np.linalg.norm(expected), atol=1e-12)
    assert np.allclose(quat_to_rot_single(q), quat_to_rot(q), atol=1e-12)
    tiny = np.array([1e-12, 0.0, -1e-12])
    assert np.allclose(quat_mul_exp_single(q, tiny), quat_mul(q, quat_exp(tiny)), atol=1e-15)
