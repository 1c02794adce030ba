"""The limb's numeric cores, compiled with numba: the physics that ``limbs/`` models and
``fast/`` drives.

``rbd`` (with ``rbd_chain`` and ``limb_chain``): the rigid-body dynamics of a tree of hinge
joints, MuJoCo's Euler step reproduced (rad, rad/s, m, kg, N m, s), and ``rbd_terms`` the
mass matrix, bias and body kinematics on their own (checked against MuJoCo); ``joints``: the
per-joint actuator sub-steps, torque loops and sensors over joint arrays; ``laws``: the single
joint's TBVC / LLTC laws and sensors compiled as written. ``jointlab.limbs`` (the Python
limb loop) and ``jointlab.fast.limb_loop`` (its compiled driver) both import these.
"""
