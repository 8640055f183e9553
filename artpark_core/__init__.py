"""artpark_core: the pure mathematics of artpark-swarm (numpy and scipy; no zenoh, rerun,
pydantic, file or network I/O).

Modules, each one idea:

* ``angles`` — the one angle wrap, mod 2π, continuity
* ``robot`` — parameters of a module (dataclasses that check themselves)
* ``kinematics`` — eqs 1–8, the polar transform, frames, body geometry, the docking target,
  the slots of a straight chain
* ``chain_model`` — an assembled chain driving as one robot (pinned couplers, the off-axle
  recursion, steady circles, the largest curvature)
* ``plant`` — the RK4 truth with actuator limits and joint stop
* ``sensing`` — the bearing sensor: measurement model h, its Jacobian, range
* ``occlusion`` — which beacons another module's body hides from the camera
* ``positioning`` — three-beacon resection (ToTal) with its quality; the paper's eqs 20–27
* ``estimation`` — estimators by name: ``resection``, ``ekf``
* ``planning.dubins`` — shortest forward paths of bounded curvature
* ``planning.pursuit`` — pure pursuit of a path of waypoints
* ``controllers`` — parking laws by name: ``paper`` (eqs 12–13), ``docking``
* ``dock`` — the docking check
* ``arrival`` — the robot side's "arrived": stop and engage the latch, on the estimate
* ``contact`` — contact between modules' bodies (broad phase, separating axes, depth)
* ``avoidance`` — the safety filter: barrier functions on covering circles, back-off
* ``scatter`` — random scatters of start poses
* ``closed_loop`` — one module parking at a fixed target
* ``section6`` — the paper's §6 experiment as printed
* ``montecarlo`` — random starts, batch runs and statistics
"""
