"""Gyro-free INS: mechanisation, error model and GPS-aided Kalman filter.

Source: Marques Filho, Kuga, Rios Neto, "Integrated GPS/INS Navigation System Based
on a Gyroscope-Free IMU", DINCON 2006 ("the paper"). Equation numbers in comments
refer to it.

Conventions (the whole project, bench/ and gfbench/ included, follows them):

Frames
    i  inertial (ECI), e  Earth-fixed (ECEF, WGS-84),
    n  local level North-East-Down at the vehicle, on *geodetic* latitude,
    b  body: x forward, y right, z down (the paper's vehicle frame v; the IMU cube
       axes are aligned with it and its centre is the b origin).
Names
    omega_ib_b  angular rate of b with respect to i, resolved in b (rad/s);
    omega_dot_ib_b its time derivative (rad/s^2); f_b specific force in b (m/s^2);
    C_nb        direction cosine matrix taking b-frame vectors to n: x_n = C_nb @ x_b
                (the paper's C_v^n); C_bn = C_nb.T.
    q_nb        unit quaternion (w, x, y, z) of the same rotation as C_nb.
    v_n         velocity of the IMU centre with respect to the Earth, in n (m/s).
    lat, lon    geodetic latitude / longitude (rad); h height above the ellipsoid (m).
Euler angles
    roll phi, pitch theta, heading psi; C_nb = Rz(psi) Ry(theta) Rx(phi)
    (aerospace z-y-x order).
Units
    SI inside (m, s, rad, m/s^2). Degrees, knots, feet, micro-g and ppm appear only
    at the edges: TOML files, the command line and reports, converted once.
Errors
    Every error is *estimated minus true*: dr = r_hat - r, dv = v_hat - v,
    domega = omega_hat - omega, db = b_hat - b; the attitude error eps = (eps_N, eps_E,
    eps_D) in n is the tilt eps_t = (eps_N, eps_E, 0), then the heading eps_D about D:
    C_nb = R(eps_D e_D) R(eps_t) C_nb_hat (R(theta): the rotation by the rotation vector
    theta), so C_nb_hat = (I - [eps x]) C_nb to first order. (As one rotation vector, a
    heading error would tilt the tilt by half its angle at second order: a tilt tied to
    the biases would no longer cancel their specific force; nav.errormodel.turn_tilt.)

The filters' design and figures: docs/filter.md; numba and its cache: docs/performance.md.
"""
import hashlib
import os
from pathlib import Path


def numba_cache_dir(package_dir, parent=None):
    """Where the package's compiled kernels are cached: a folder named by a hash of all its
    sources, in parent (by default the package's __pycache__). numba invalidates a kernel's
    cache only when the kernel's own file changes, not when a helper compiled into it does
    (nav.jit, earth, rotation, states): a changed helper would otherwise keep running its
    old code, silently."""
    digest = hashlib.sha256()
    for f in sorted(Path(package_dir).glob('*.py')):
        digest.update(f.name.encode() + b'\0' + f.read_bytes() + b'\0')
    parent = Path(package_dir) / '__pycache__' if parent is None else Path(parent)
    return parent / f'numba-{digest.hexdigest()[:16]}'


def user_cache_dir():
    """The per-user cache of gfbench (XDG base directories: $XDG_CACHE_HOME/gfbench, by
    default ~/.cache/gfbench), or None without a home folder."""
    base = os.environ.get('XDG_CACHE_HOME', '')
    if not os.path.isabs(base):          # unset, empty or relative: the spec says ignore it
        base = os.path.expanduser(os.path.join('~', '.cache'))
    return Path(base) / 'gfbench' if os.path.isabs(base) else None


def _single_threaded_blas():
    # numpy's OpenBLAS starts a thread per core when it loads (~0.13 s of CPU in every
    # process) for products of a few rows, which one thread does faster; a user's setting
    # wins. bench and gfbench import this package first, so this runs before numpy loads.
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


def _use_numba_cache_dir():
    # before any kernel module imports numba; a user's NUMBA_CACHE_DIR wins. The package's
    # __pycache__ if it can be written (a checkout, a venv of the user's), else the user's
    # cache (an installed package's folder may be read-only: numba would then fall back to
    # a cache of its own, keyed by each kernel's file only); neither leaves numba its own
    if 'NUMBA_CACHE_DIR' in os.environ:
        return
    package = Path(__file__).resolve().parent
    for parent in filter(None, (package / '__pycache__', user_cache_dir())):
        path = numba_cache_dir(package, parent)
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK):     # numba skips a cache folder it cannot write to
            os.environ['NUMBA_CACHE_DIR'] = str(path)
            return


_single_threaded_blas()
_use_numba_cache_dir()
