"""numba's side of the nav package: what the compiled kernels share.

Only the filter's kernel modules (errormodel, kalman, measurements, mechanisation, filter)
import this, so processes that merely describe runs (nav.states) never load numba.

Compiled copies of the plain helpers the kernels call (earth's radii and gravity,
rotation.skew, states.n_states), and matrix products: numba's own @ calls SciPy's BLAS, which this project does not depend on; and at the filter's
sizes (3 x 3 blocks, 18 x 18 covariances) a loop is as fast. The loop skips the left factor's
zeros: the error model's F is mostly zeros (decoupled blocks, the random walks' zero rows),
and so are its powers' leading terms and the measurement rows.
"""
import numpy as np
from numba import njit

from . import earth, rotation, states

radii = njit(cache=True)(earth.radii)
gravity_down = njit(cache=True)(earth.gravity_down)
dgravity_down = njit(cache=True)(earth.dgravity_down)
skew = njit(cache=True)(rotation.skew)
n_states = njit(cache=True)(states.n_states)


@njit(cache=True)
def matmul(A, B):
    """A @ B of 2-d float arrays."""
    C = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            if a != 0.0:
                for j in range(B.shape[1]):
                    C[i, j] += a * B[k, j]
    return C
