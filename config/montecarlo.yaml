# ehs montecarlo: the parameters drawn for each run (the default study; --draws FILE for yours).
# uniform: [low, high] | normal: [mean, std] | log_uniform: [low, high]; relative: true = a
# factor on the value in force (config/ehs.yaml, --params, --set). Only the plant (the truth)
# is drawn: the controller keeps its nominal model, so every draw is a plant-model mismatch.
# settings: the study's own defaults, applied before --params files and --set (which win).
settings:
  # the plant's error control (rodas3, the default method), looser than a single run's 3e-9 rad:
  # still within 1e-8 rad of scipy Radau on bench/plant_accuracy.py's profiles (8.4e-9 at most;
  # looser changes nothing: the friction-knee condition sets the steps there); over 40 default
  # draws of C4 the metrics move by 2.6e-6 relative (median), 8e-5 at most, but for one draw
  # that is as far from 1e-10 at 3e-9 as at 1e-7 (a run sensitive to any perturbation)
  plant.integrator.error_tol: 1.0e-7
draws:
  plant.beta:               {uniform: [0.7, 1.3], relative: true}   # bulk modulus +-30 %
  plant.inertia:            {uniform: [0.5, 1.5], relative: true}   # J +-50 %
  plant.leak_coefficient:   {uniform: [0.0, 3.0], relative: true}   # leakage 0-3x
  plant.viscous_friction:   {uniform: [0.5, 1.5], relative: true}   # friction +-50 %
  plant.coulomb_friction:   {uniform: [0.5, 1.5], relative: true}
  plant.noise.power:        {log_uniform: [1.0e-15, 1.0e-12]}       # [rad^2 s]
  plant.load_torque:        {uniform: [10.0, 30.0]}                 # [N m]
  plant.scenario.leak_start: {uniform: [5.0, 7.0]}                  # [s] (paper: 6)
  plant.scenario.load_start: {uniform: [11.0, 13.0]}                # [s] (paper: 12)
