# The lab's open-loop program (handout Q5 and Q8) for `ros2 run pms_ident experiment`:
#   ros2 run pms_ident experiment --ros-args -p program_file:=<share>/pms_ident/config/lab_experiments.yaml
# or as a parameter file: --ros-args --params-file .../lab_experiments.yaml
# Units: V, s, rad/s. About 31 s of experiment time (about 15 s wall in lockstep at 1 kHz).
experiment:
  ros__parameters:
    sequence: [step, sine]
    initial_rest: 0.5           # [s] at 0 V before the first step
    final_rest: 0.3             # [s] at 0 V after the sweep
    step:                       # Q5: steps of 0.5, 1.0 and 2.5 V, each followed by its negative
      amplitudes: [0.5, 1.0, 2.5]   # [V]; the 2.5 V step is held out to validate the models
      hold: 0.3                 # [s] per step: 30 tau of the ~10 ms time constant
      rest: 0.3                 # [s] at 0 V after each step
      repeats: 1
      both_signs: true
    sine:                       # Q8: 0.5 V sine sweep from 2 rad/s, 5 frequencies per decade
      amplitude: 0.5            # [V]
      offset: 0.0               # [V]
      start_frequency: 2.0      # [rad/s]
      stop_frequency: 600.0     # [rad/s]: 2 ... 502 rad/s, 13 frequencies
      per_decade: 5
      settle_cycles: 1          # whole cycles left out of the fit (3.1 s at 2 rad/s)
      measured_cycles: 2        # whole cycles fitted
      min_settle_time: 0.05     # [s]: at least 5 tau of settling at high frequency
      min_measured_time: 0.2    # [s]: at least 200 samples fitted at high frequency
      rest: 0.0                 # [s] between frequencies: back to back, each from phase 0
