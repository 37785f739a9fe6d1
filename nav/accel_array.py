"""Accelerometer arrays: geometry, the forward model A(f, omega_dot, omega) and its inverse.

Sensor j sits at r_j (m, body frame, from the array centre) with unit sensing axis n_j:

    A_j = n_j . (f_b + omega_dot x r_j + omega x (omega x r_j))

which is linear in (f_b, omega_dot) and quadratic in omega. For >= 6 well-placed sensors
the linear part has full column rank and the least-squares inverse gives
f_b and omega_dot from A and omega; for the paper's cube it reduces to eq. (1)-(2).
An array whose linear part is rank-deficient is refused, with what its outputs miss.
Bundled arrays (layouts()): the paper's cube, and nav/layouts.toml's, each given in units
of a size L (the cube's half-size) or in metres; read_accelerometers() reads the
[[accelerometers]] tables of that file and of a flight profile alike (read_vector, their
[x, y, z]).
"""
from dataclasses import dataclass
from functools import cache, cached_property
from pathlib import Path

import numpy as np

from .tomlconfig import Table, read_toml

SQRT2 = np.sqrt(2.0)
LAYOUTS_FILE = Path(__file__).with_name("layouts.toml")
# numerical rank of the design matrix, its rotation columns scaled by the array's size
# (so the test does not depend on the unit of length): singular values below this part
# of the largest are none. A least-squares inverse that amplifies the outputs' noise a
# million times more in one direction than in another navigates nothing.
RANK_TOLERANCE = 1e-6

# Indices of the quadratic monomials m(omega) = [wx^2, wy^2, wz^2, wy wz, wz wx, wx wy].
_MONOMIAL_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (2, 0), (0, 1))


_FIRST, _SECOND = (list(k) for k in zip(*_MONOMIAL_PAIRS))


def monomials(omega):
    """m(omega) = [wx^2, wy^2, wz^2, wy wz, wz wx, wx wy] (..., 6)."""
    w = np.asarray(omega, dtype=float)
    # one indexed product, not a stack of six: the filter takes it every epoch
    return w[..., _FIRST] * w[..., _SECOND]


def _times_transpose(X, M):
    """X @ M.T for X (..., k), M (m, k), as k elementwise products and sums."""
    out = X[..., :1] * M[:, 0]
    for j in range(1, M.shape[1]):
        out = out + X[..., j:j + 1] * M[:, j]
    return out


@dataclass(frozen=True)
class AccelArray:
    """r_m: (m, 3) sensor positions (m); axes: (m, 3) unit sensing axes, both in b."""
    r_m: np.ndarray
    axes: np.ndarray

    def __post_init__(self):
        r = np.asarray(self.r_m, dtype=float)
        n = np.asarray(self.axes, dtype=float)
        if r.ndim != 2 or r.shape[1] != 3 or n.shape != r.shape:
            raise ValueError(f"accelerometer array: positions {r.shape} and axes {n.shape} "
                             "must both be (m, 3)")
        if len(r) < 6:
            raise ValueError(f"accelerometer array: {len(r)} sensors, at least 6 are needed")
        if not np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9):
            raise ValueError("accelerometer array: sensing axes must be unit vectors")
        unseen = _unobserved(r, n)
        if unseen:
            raise ValueError(f"accelerometer array: the geometry cannot separate specific "
                             f"force from angular acceleration ({unseen})")
        object.__setattr__(self, 'r_m', r)
        object.__setattr__(self, 'axes', n)

    @property
    def size(self):
        return len(self.r_m)

    @cached_property
    def design(self):
        """M (m, 6): A = M @ [f_b; omega_dot] + c(omega)."""
        return np.hstack([self.axes, np.cross(self.r_m, self.axes)])

    @cached_property
    def quad(self):
        """Q (m, 6): centripetal part c(omega) = Q @ m(omega), from n.(w x (w x r))."""
        n, r = self.axes, self.r_m
        # n.(w x (w x r)) = (n.w)(r.w) - (n.r)|w|^2
        Q = np.empty((self.size, 6))
        for k, (i, j) in enumerate(_MONOMIAL_PAIRS):
            sym = n[:, i] * r[:, j] + (n[:, j] * r[:, i] if i != j else 0.0)
            Q[:, k] = sym - (n * r).sum(1) * (i == j)
        return Q

    @cached_property
    def pinv(self):
        """(6, m) least-squares inverse of the design matrix."""
        return np.linalg.pinv(self.design)

    @cached_property
    def P_f(self):
        """(3, m): f_b = P_f @ A + K_f @ m(omega) (eq. (2) for the cube: J2 / (2 sqrt 2))."""
        return self.pinv[:3]

    @cached_property
    def P_w(self):
        """(3, m): omega_dot = P_w @ A + K_w @ m(omega) (eq. (1): J1 / (2 sqrt 2 L))."""
        return self.pinv[3:]

    @cached_property
    def K_f(self):
        return -self.P_f @ self.quad

    @cached_property
    def K_w(self):
        return -self.P_w @ self.quad

    def measure(self, f_b, omega_dot, omega):
        """Ideal outputs A (..., m) for body quantities (..., 3). Each row's sums are formed
        term by term, in one order whatever the number of rows (a matrix product's rounding
        depends on it), so outputs made in pieces of any size are the same bits."""
        lin = np.concatenate([np.asarray(f_b, float), np.asarray(omega_dot, float)], -1)
        return _times_transpose(lin, self.design) + _times_transpose(monomials(omega), self.quad)

    def specific_force(self, A):
        """f_b (..., 3) of outputs A (..., m) without the centripetal term (which needs the
        rate): levelling, the parked-motion check and re-alignment take it."""
        return A @ self.P_f.T

    def solve(self, A, omega):
        """(f_b, omega_dot) from outputs A (..., m) and the rate omega (..., 3)."""
        m = monomials(omega)
        return A @ self.P_f.T + m @ self.K_f.T, A @ self.P_w.T + m @ self.K_w.T


def _unobserved(r, n):
    """'' if the design matrix [n, r x n] has rank 6 (to RANK_TOLERANCE), else the rank
    and a combination of f_b and omega_dot the outputs do not see."""
    size = np.abs(r).max()
    scale = size if size > 0 else 1.0
    _, s, vt = np.linalg.svd(np.hstack([n, np.cross(r / scale, n)]))
    rank = int((s > RANK_TOLERANCE * s[0]).sum())
    if rank == 6:
        return ''
    v = vt[-1]          # a null direction: outputs unchanged by f = v_f, omega_dot = v_w / scale
    parts = [f"{what} {_direction(x)}" for what, x in
             (('specific force along', v[:3]), ('angular acceleration about', v[3:]))
             if np.linalg.norm(x) > 1e-3]
    more = f" (one of {6 - rank} such directions)" if rank < 5 else ""
    return f"rank {rank} < 6: the outputs do not see {' with '.join(parts)}{more}"


def _direction(x):
    """A unit vector's text, its largest component positive (a direction has no sign)."""
    x = x / np.linalg.norm(x)
    x = x if x[np.argmax(np.abs(x))] > 0 else -x
    return '[' + ', '.join(f"{round(c, 3) + 0.0:g}" for c in x) + ']'   # (+ 0.0: no '-0')


@dataclass(frozen=True, eq=False)
class Layout:
    """A bundled array: positions r (m, 3), in units of L if `scaled` else in m, and unit
    sensing axes n (m, 3), in b from the IMU centre."""
    name: str
    description: str
    r: np.ndarray
    n: np.ndarray
    scaled: bool

    @property
    def size(self):
        return len(self.r)

    def array(self, L_m=None):
        """The AccelArray of this layout at size L (m; for a scaled layout only)."""
        if not self.scaled:
            if L_m is not None:
                raise ValueError(f"layout {self.name!r} is in metres: no size L applies")
            return AccelArray(self.r, self.n)
        if L_m is None or not L_m > 0:
            raise ValueError(f"layout {self.name!r}: the size L must be > 0 m, got {L_m}")
        return AccelArray(self.r * L_m, self.n)


# The paper's cube (Fig. 1, eq. (3)-(4)): one sensor at the centre of each face of a cube of
# height 2L, sensing along a face diagonal. Positions in units of L, axes times sqrt(2).
_CUBE_R = np.array([(0, 0, -1), (0, -1, 0), (-1, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], float)
_CUBE_N = np.array([(1, 1, 0), (1, 0, 1), (0, 1, 1), (0, -1, 1), (-1, 0, 1), (-1, 1, 0)], float)
CUBE = Layout('cube', "the paper's six accelerometers at the face centres of a cube of "
              "half-size L, along face diagonals (Fig. 1)", _CUBE_R, _CUBE_N / SQRT2, True)


def cube(L_m):
    """The paper's six-accelerometer cube with half-size L (m)."""
    return CUBE.array(L_m)


def read_accelerometers(entries, position_key, limit_m=None):
    """(r, n), (m, 3) each, of [[accelerometers]] Tables that hold position_key = [x, y, z]
    (each within +-limit_m if given) and axis = [x, y, z]: any non-zero length, normalised
    (so [1, 1, 0] is the diagonal between x and y). Errors are the Tables' own."""
    within = (f"a coordinate in m within +-{limit_m:g} m of the IMU centre"
              if limit_m is not None else "a number")
    r, n = [], []
    for t in entries:
        r.append(read_vector(t, position_key, within,
                         None if limit_m is None else lambda x: abs(x) <= limit_m))
        axis = np.array(read_vector(t, 'axis', 'a number'))
        norm = np.linalg.norm(axis)
        if not norm > 0:
            t.fail('axis', "[0, 0, 0] senses nothing; expected a sensing direction [x, y, z] "
                           "(of any length: it is normalised)")
        n.append(axis / norm)
    return np.array(r, float).reshape(-1, 3), np.array(n, float).reshape(-1, 3)


def read_vector(t, key, expected, ok=None):
    """The [x, y, z] at `key` of Table t, each a number as expected (and passing ok)."""
    v = t.get(key, list, 'an array of 3 numbers [x, y, z]', lambda x: len(x) == 3)
    return tuple(t.check(f'{key}[{i}]', x, float, expected, ok) for i, x in enumerate(v))


@cache
def layouts():
    """{name: Layout} of the bundled arrays: the paper's cube, then nav/layouts.toml's."""
    top = Table(read_toml(LAYOUTS_FILE), LAYOUTS_FILE, None)
    out = {CUBE.name: CUBE}
    for name in top.data:
        t = top.table(name, ('description', 'accelerometers'))
        entries = t.tables('accelerometers', ('position_L', 'position_m', 'axis'),
                           'a table with position_L or position_m, and axis')
        keys = {k for e in entries for k in e.data if k != 'axis'}
        if len(keys) != 1:
            t.fail('accelerometers', f"positions in {sorted(keys) or 'none'}; expected "
                                     "position_L (units of L) or position_m for every one")
        key = keys.pop()
        r, n = read_accelerometers(entries, key)
        out[name] = Layout(name, t.get('description', str, 'a one-line description'), r, n,
                           key == 'position_L')
    return out
