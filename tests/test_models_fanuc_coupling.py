"""FANUC J2/J3 coupling: J3_fanuc = q3_urdf - q2_urdf, and the interaction limit."""

import numpy as np
import pytest

from handover.errors import ValidationError
from handover.models.fanuc_coupling import (J3_FANUC_RANGE_RAD, check_j2_j3_interaction, fanuc_to_urdf,
                                            urdf_to_fanuc)


def test_only_j3_changes_and_the_maps_are_inverse():
    q = np.array([0.1, 0.4, 0.9, -0.2, 0.3, 1.0])
    j = urdf_to_fanuc(q)
    assert np.allclose(j, [0.1, 0.4, 0.5, -0.2, 0.3, 1.0])
    assert np.allclose(fanuc_to_urdf(j), q)
    assert q[2] == 0.9                                   # input untouched
    rng = np.random.default_rng(0)
    many = rng.normal(size=(50, 6))
    assert np.allclose(fanuc_to_urdf(urdf_to_fanuc(many)), many)   # batches too


def test_the_map_is_linear_so_rates_convert_the_same_way():
    q, dq = np.array([0, 0.3, 0.2, 0, 0, 0]), np.array([0, 0.5, -0.1, 0, 0, 0])
    h = 1e-3
    rate = (urdf_to_fanuc(q + h * dq) - urdf_to_fanuc(q)) / h
    assert np.allclose(rate, urdf_to_fanuc(dq))
    assert urdf_to_fanuc(dq)[2] == pytest.approx(-0.6)


def test_interaction_limit():
    lo, hi = J3_FANUC_RANGE_RAD
    assert np.rad2deg([lo, hi]) == pytest.approx([-70, 213])
    check_j2_j3_interaction(np.array([0, 1.0, 1.0 + hi - 1e-6, 0, 0, 0]))
    with pytest.raises(ValidationError, match="J3_fanuc = q3 - q2"):
        check_j2_j3_interaction(np.array([0, 1.5, 1.5 + lo - 0.01, 0, 0, 0]))
    with pytest.raises(ValidationError) as info:
        check_j2_j3_interaction(np.array([0, -1.0, hi - 0.5, 0, 0, 0]))
    assert info.value.field == "q[2]-q[1]"
