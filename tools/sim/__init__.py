"""The approach simulator, in one place.

* :mod:`tools.sim.scenario`: every parameter of an approach, strict TOML loading;
* :mod:`tools.sim.trajectory`: the flight path (glide path, turbulence, crab) and its derivatives;
* :mod:`tools.sim.simulator`: truth, IMU samples (through :mod:`fusion.imu_model`, the error model
  the filter shares) and camera frames;
* :mod:`tools.sim.observer`: the simulated line observer (noisy corners and edge points) and the
  pose envelope of the solver benchmarks;
* :mod:`tools.sim.render`: camera images of the airport, with their per-frame truth;
* :mod:`tools.sim.log`: a simulation written as an MCAP log, as a ROS 2 system records it.
"""
