# Section 4 inverted pendulum, J W' = u - m g l sin(w) - tau_f W (n = 2).
# m, l, J, tau_f, g are not given by the paper: values are assumptions A1-A3 of
# reports/reconstruction.md (friction-dominated so that the torque the leader demands peaks
# near t = 7 s and 13 s).
kind: pendulum
order: 2
mass: 1.0        # m [kg]
gravity: 9.81    # g [m/s^2]
length: 1.0      # l [m]
inertia: 1.0     # J [kg m^2] = m l^2 (point mass): unit input gain as in eq. (1)
friction: 25.0   # tau_f [N m s / rad]
