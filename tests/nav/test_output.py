"""The filter's output records: the covariance record beside each nav state holds the 3 x 3
blocks of the filter's P, in the units the score compares (position in N, E, D metres)."""
import numpy as np
import pytest

from gfbench.offline import pipeline
from nav import earth, output
from nav.states import DBG, DR, DV, DW, EPS, covariance_matrices


def recorded(monkeypatch, run, cfg, ins):
    """(NavResult, the P of each record) of an INS over an offline run: P as the state log
    was handed it when it wrote each record."""
    seen = []
    write = output.StateLog.write

    def spy(self, ins_, P, aligning):
        seen.append(P.copy())           # the filter updates its P in place afterwards
        write(self, ins_, P, aligning)
    monkeypatch.setattr(output.StateLog, 'write', spy)
    res = pipeline.navigate(run, cfg, ins, 'consumer')
    return res, np.array(seen)


@pytest.mark.parametrize('ins', ['gf', 'gyro'])
def test_the_covariance_records_are_the_blocks_of_p(monkeypatch, short_profile, ins):
    cfg = pipeline.nav_config(short_profile)
    run = pipeline.simulate(short_profile, 1, cfg=cfg)
    res, P = recorded(monkeypatch, run, cfg, ins)
    S, C = res.states, covariance_matrices(res.covariances)
    assert len(P) == len(S) == len(C) > 800 and (res.covariances['t_s'] == S['t_s']).all()
    # the error state's blocks as they are, bit for bit: velocity, attitude, and the rate
    # (the GF-INS's rate state; the gyro INS's rate error -dbg + wg: its gyro-bias block
    # plus the last sample's white noise N^2 rate / 2, as its sigma_omega)
    assert np.array_equal(C[:, 1], P[:, DV, DV]) and np.array_equal(C[:, 2], P[:, EPS, EPS])
    if ins == 'gf':
        assert np.array_equal(C[:, 3], P[:, DW, DW])
    else:
        gyro = pipeline.gyro_config(cfg, short_profile.imu, 'consumer').gyro
        white = gyro.noise_density ** 2 * short_profile.imu.rate_hz / 2
        assert np.allclose(C[:, 3], P[:, DBG, DBG] + white * np.eye(3), rtol=1e-14, atol=0)
    # the position's (dlat, dlon, dh) in N, E, D metres at the state's position: T P T,
    # T = diag(R_M + h, (R_N + h) cos lat, -1) (nav.earth.position_error_ned's scaling)
    R_N, R_M = np.array([earth.radii(lat) for lat in S['lat_rad']]).T
    T = np.zeros((len(S), 3, 3))
    T[:, 0, 0], T[:, 1, 1] = R_M + S['h_m'], (R_N + S['h_m']) * np.cos(S['lat_rad'])
    T[:, 2, 2] = -1.0
    assert np.allclose(C[:, 0], T @ P[:, DR, DR] @ T, rtol=1e-12, atol=0)
    # P is symmetric, so the upper triangles are the whole blocks; and positive definite
    assert all(np.array_equal(P[:, s, s], np.swapaxes(P[:, s, s], 1, 2)) for s in (DR, DV, EPS))
    assert (np.linalg.eigvalsh(C) > 0).all()
    # the diagonals are the record's sigma^2, to the rounding of a square root
    sigma_ned = np.abs(np.einsum('nii->ni', T) * S['sigma_r'])
    for k, sigma in enumerate((sigma_ned, S['sigma_v'], S['sigma_eps'], S['sigma_omega'])):
        assert np.allclose(np.einsum('nii->ni', C[:, k]), sigma ** 2, rtol=1e-14, atol=0), k
