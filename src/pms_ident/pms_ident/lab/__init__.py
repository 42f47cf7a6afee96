"""``ros2 run pms_ident lab``: the whole MEM01 lab (Q1–Q18) as ROS nodes, and its report.

Every experiment runs the installed executables as separate processes on a ROS domain —
driver, recorder, experiment, identifier, controllers — and is captured as a rosbag2 MCAP
bag; the analysis reads those bags. In lockstep the closed-loop experiments run several at
once (``--jobs``), each on a domain of its own; the results are those of one at a time.
The modules follow the data:

1. run — :mod:`~pms_ident.lab.options` (what to run on), :mod:`~pms_ident.lab.experiments`
   (setpoints and programs), :mod:`~pms_ident.lab.runtime` (processes, the monitor node)
   and :mod:`~pms_ident.lab.stages` (one experiment each, returning its bag);
2. analysis — :mod:`~pms_ident.lab.analysis`: the bags through the ROS-free cores
   (identification, controller design, rig versus simulation), plain numbers out;
3. report — :mod:`~pms_ident.lab.handout_page` lays the numbers out as the handout's
   sections on an :class:`~pms_ident.lab.html_page.HtmlPage`; it computes nothing.

:mod:`~pms_ident.lab.main` runs the three in order. Ctrl-C stops every process the run
started (SIGINT, then SIGKILL).
"""
