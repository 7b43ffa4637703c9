# Effectively unsaturated (for cross-checks of the engine against solve_ivp).
u_min: -1.0e9
u_max: 1.0e9
