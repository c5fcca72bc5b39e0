"""Deployment to the real robots: camera vision, serial/radio link, firmware, safety.

- ``mrt_deploy.vision``: calibration, homography, HSV/ArUco detection, synthetic frames;
- ``mrt_deploy.protocol``: the wheel-speed frame (shared with the micro:bit firmware);
- ``mrt_deploy.link``: ``SerialLink`` / ``DryRunLink`` to the bridge micro:bit;
- ``mrt_deploy.safety``: ``SafetySupervisor`` and the ``guarded(link)`` context;
- ``mrt_deploy.firmware``: MicroPython programs for the bridge and the cars;
- ``mrt_deploy.policies``: the planner / path follower / point follower of a run, classical or an
  ``mrt_train`` checkpoint (a learned GridPath planner included);
- ``mrt_deploy.loop``, ``mrt_deploy.sil``: the hardware loop and its software-in-the-loop twin;
- ``mrt_deploy.cli``: the ``mrt-deploy`` command.
"""
