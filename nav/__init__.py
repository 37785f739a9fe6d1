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
    domega = omega_hat - omega, db = b_hat - b; the attitude error eps (in n) is
    defined by C_nb_hat = (I - [eps x]) C_nb.
"""
