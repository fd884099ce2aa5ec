"""Learners: stable-baselines3 (``sb3``, its algorithm table ``registry``, model selection and
evaluation history), CMA-ES (``cmaes``) and TorchRL MAPPO (``mappo``, graph actor ``gnn``)."""
