name: rk4
dt: 1.0e-3          # RK4 step [s]; stability limit 2.785 tau beta = 5.6 ms
sample_dt: 1.0e-3   # output sampling [s], an integer multiple of dt
t_end: 20.0
method: LSODA
rtol: 1.0e-8
atol: 1.0e-10
max_step: 0.01
