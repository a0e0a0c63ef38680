# Domain-randomisation ranges, schema atmo-randomization/1: uniform in [low, high], SI units.
schema: atmo-randomization/1
source: 'session 18: paper ranges with T_m and delay widened'
parameters:
  thrust_coefficient:
    nominal: 28.15
    low: 22.52
    high: 33.78
    unit: N
    rule: 'no data: paper default +/-20 % around the vehicle value'
  moment_coefficient:
    nominal: 0.018
    low: 0.0144
    high: 0.0216
    unit: m
    rule: 'no data: paper default +/-20 % around the vehicle value'
  motor_time_constant:
    nominal: 0.15
    low: 0.08
    high: 0.25
    unit: s
    rule: 'session 18 experiment: paper U(0.10, 0.20) s widened to U(0.08, 0.25) s'
  observation_delay:
    nominal: 0.02
    low: 0.0
    high: 0.06
    unit: s
    rule: 'session 18 experiment: [0, 0.04] s widened to [0, 0.06] s'
  tilt_rate_limit:
    nominal: 0.392699
    low: 0.314159
    high: 0.471239
    unit: rad/s
    rule: 'no data: paper default +/-20 % around the vehicle value'
