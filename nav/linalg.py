"""Matrix products for numba-compiled code.

numba's own @ calls SciPy's BLAS, which this project does not depend on; and at the filter's
sizes (3 x 3 blocks, 18 x 18 covariances) a loop is as fast. The loop skips the left factor's
zeros: the error model's F is mostly zeros (decoupled blocks, the random walks' zero rows),
and so are its powers' leading terms and the measurement rows.
"""
import numpy as np
from numba import njit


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
