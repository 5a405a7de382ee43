"""The digital twin: the MuJoCo model of the arm and everything that runs it.

Layer 1: imports only the package root (:mod:`fcra_sim.arm`, :mod:`fcra_sim.config`) and
``controllers``. ``model`` builds the MJCF, ``sim_arm`` is the twin as an
:class:`~fcra_sim.arm.Arm`, ``kinematics`` the end-effector and cable maps, ``stress`` bounded
commands that try to break it, ``mlp_arm`` an Arm from a learned forward model, ``env`` the
Gymnasium environment over the twin, whose versions ``env_parts`` composes.
"""
