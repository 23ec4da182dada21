"""Policy: the observation builder shared with the simulator, and the ONNX runner.

Training code (``td3``, ``ddpg``, ``export``) needs torch and is imported only by training.
"""
