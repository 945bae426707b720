"""Hardware-in-the-loop emulator: runs the GENERATED controller artifacts against hardware models.

Layers, each its own module (one idea per module):

- :mod:`emulator.timer` — the tick-interrupt timeline (period, crystal error, jitter, latency,
  masked stretches and the ticks they lose), mapped to real times vectorised;
- :mod:`emulator.targets.psoc5lp` — the generated PSoC 5LP C core compiled for the host with a small
  C harness (``emulator/harness/``) and driven over N ISR invocations;
- :mod:`emulator.targets.s7200` — the generated STL listing on the S7-200 interpreter
  (:mod:`emulator.s7200`);
- :mod:`emulator.relay` — operate/release delays with spread, contact bounce, direction relays
  with interlock, operation counts;
- :mod:`emulator.plants.lab` — relay-switched DC motor, trolley and single pendulum (the paper's
  laboratory rig, §4.3);
- :mod:`emulator.plants.crane` — ramp/bandwidth-limited speed drive feeding the nonlinear
  spreader–container model of :mod:`shapegen.dynamics.multibody`;
- :mod:`emulator.operator` — joystick press/hold/release scripts (scripted or random);
- :mod:`emulator.params` — the parameter file (keys and defaults: the settings schema; ``default_params.toml`` is it written out);
- :mod:`emulator.run` — one emulation and its figures; :mod:`emulator.montecarlo` — many;
- :mod:`emulator.trace` — VCD and PNG output.
"""
