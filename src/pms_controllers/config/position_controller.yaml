# position_controller: position P + tachometer feedback (d acts on the tachometer speed), 2 %
# overshoot at the rise time of P alone; designed by `ros2 run pms_controllers design` for k =
# 168.29 rad/s per V, tau = 0.01017 s
/**:
  ros__parameters:
    p: 0.71199101500363  # [V per rad]
    i: 0.0  # [V per rad s]
    d: 0.004286752608496576  # [V per rad/s (tachometer)]
    setpoint_weight: 1.0  # [b, 0..1]
    u_clamp_min: -2.5  # [V]
    u_clamp_max: 2.5  # [V]
    antiwindup_strategy: back_calculation  # [back_calculation | conditional_integration | none]
    tracking_time_constant: 0.0  # [s, 0 = sqrt(d/i), else p/i]
