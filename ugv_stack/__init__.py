"""ugv-stack: sim-to-real deployment stack for an agricultural ground robot.

The onboard path (``ugv_stack`` without ``ugv_stack.policy.train*``) imports neither torch nor
pybullet; the simulator lives in the top-level ``sim`` package and training code in
``ugv_stack.policy.td3`` / ``ddpg``, imported only by the ``train`` command.
"""

__version__ = "0.1.0"
