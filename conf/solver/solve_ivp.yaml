# Reference path: scipy.integrate.solve_ivp through the same compiled right-hand side.
name: solve_ivp
dt: 1.0e-3
sample_dt: 1.0e-3
t_end: 20.0
method: LSODA       # LSODA | Radau | BDF | RK45 | DOP853
rtol: 1.0e-8
atol: 1.0e-10
max_step: 0.01
