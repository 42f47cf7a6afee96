# velocity_controller: velocity PI, closed-loop double pole at -196.7 rad/s, setpoint weight
# cancelling the PI zero; designed by `ros2 run pms_controllers design` for k = 168.29 rad/s per
# V, tau = 0.01017 s
/**:
  ros__parameters:
    p: 0.017826371145047242  # [V per rad/s]
    i: 2.337118471982595  # [V per rad]
    d: 0.0  # [V per rad/s^2]
    setpoint_weight: 0.6666666666666666  # [b, 0..1]
    u_clamp_min: -2.5  # [V]
    u_clamp_max: 2.5  # [V]
    antiwindup_strategy: back_calculation  # [back_calculation | conditional_integration | none]
    tracking_time_constant: 0.0  # [s, 0 = sqrt(d/i), else p/i]
