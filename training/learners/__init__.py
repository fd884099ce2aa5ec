"""Learners behind one registry and protocol (``registry``): stable-baselines3 (``sb3``, its
algorithm classes ``sb3_algorithms``, saved models as policies ``sb3_policy``, model selection
and evaluation history), CMA-ES (``cmaes``), TorchRL MAPPO (``mappo``, graph actor ``gnn``) and
BenchMARL's MAPPO, IPPO and MADDPG (``benchmarl_learner``)."""
