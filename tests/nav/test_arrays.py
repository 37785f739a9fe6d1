"""The GF-INS on arrays other than the paper's cube: its error model's array blocks for
any geometry, and a twelve-accelerometer array navigating the default flight within the
bounds the cube is held to (tests/nav/test_filter.py)."""
import numpy as np
import pytest
from test_filter import check_seeds

from bench.profile import load_profile
from helpers import bundled_copy
from nav.accel_array import layouts
from nav.errormodel import system_matrix
from nav.rotation import mat_from_euler
from nav.states import DB, DV, DW

STEP = 1e-3     # rad/s and m/s^2: the outputs are quadratic in the rate, linear in the
                # biases, so central differences have no truncation, only rounding


@pytest.mark.parametrize('name', list(layouts()))
def test_the_error_model_s_array_blocks_match_finite_differences(name):
    # d/dt of the rate and velocity errors through the array (eq. (21)-(24) generalised):
    # omega_dot_hat = P_w (A - b_hat) + K_w m(omega_hat), f_hat = P_f (A - b_hat) +
    # K_f m(omega_hat), v' = C f; differentiated here through the array's own inverse
    layout = layouts()[name]
    array = layout.array(0.1 if layout.scaled else None)
    rng = np.random.default_rng(5)
    C = mat_from_euler(0.4, 0.1, 2.0)
    w = np.array([0.3, -0.2, 0.25])
    A = array.measure(np.array([0.8, 1.1, -11.2]), np.array([0.5, -0.2, 0.1]), w)
    b = rng.normal(0, 0.2, array.size)

    def rates(w_hat, b_hat):
        f, wd = array.solve(A - b_hat, w_hat)
        return np.r_[C @ f, wd]

    m = array.size
    fd = np.zeros((6, 3 + m))
    for j in range(3 + m):
        dw, db = np.zeros(3), np.zeros(m)
        (dw if j < 3 else db)[j if j < 3 else j - 3] = STEP
        fd[:, j] = (rates(w + dw, b + db) - rates(w - dw, b - db)) / (2 * STEP)
    F = system_matrix(array, 0.7, 1000.0, np.array([50.0, 10.0, -2.0]), C, np.zeros(3), w)
    analytic = np.block([[F[DV, DW], F[DV, DB]], [F[DW, DW], F[DW, DB]]])
    # rounding of two evaluations of terms of size |A| |P| (the inverse's gain times the
    # outputs), a few tens of operations each, over the step
    size = np.abs(A).max() * max(np.abs(array.P_f).sum(1).max(), np.abs(array.P_w).sum(1).max())
    assert np.allclose(analytic, fd, rtol=1e-9, atol=100 * np.finfo(float).eps * size / STEP)


def test_a_twelve_accelerometer_array_navigates_the_default_flight(tmp_path):
    # the default profile, the paper's grade, the cube swapped for four triads at the
    # vertices of a tetrahedron of the same L: the checks the cube passes (consistency,
    # accuracy) on the seeds `make test` runs, with its band for three seeds
    path = bundled_copy(tmp_path, 'c172x-takeoff-pattern', 'half_size_m = 0.1\n',
                        'layout = "tetrahedron-12"\nhalf_size_m = 0.1\n')
    profile = load_profile(str(path))
    assert profile.imu.layout == 'tetrahedron-12'
    check_seeds((1, 2, 3), (0.45, 0.85), profile)
