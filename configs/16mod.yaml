# Sixteen modules scattered at random over about 9 x 8 m assemble into one chain.
# Run: artpark-swarm up configs/16mod.yaml     Check: artpark-swarm validate configs/16mod.yaml
swarm: sixteen
zenoh:
  listen: [tcp/127.0.0.1:7449]    # loopback only
sim:
  dt: 0.01
  control_period: 0.05
  duration: 1500.0
  seed: 16
  join_timeout: 120.0             # sixteen processes starting on a small machine
  step_timeout: 30.0
robot:
  limits: {v_max: 0.3, omega_max: 1.0, phi_max_deg: 60.0}
  tolerance: {position: 0.005, heading_deg: 1.0}
controller:
  name: docking
perception:
  feedback: beacons
  sigma_deg: 0.1
modules:
  scatter: {n: 16, area: [9.0, 8.0], min_separation: 1.0, seed: 16}
assembly:
  head: auto
  order: auto
