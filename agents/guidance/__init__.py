"""Learned guidance: the three-branch TD3 policy, its training, evaluation and courses."""
