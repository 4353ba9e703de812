"""Learned guidance, the runtime side: the three-branch networks, the policy and the shipped weights.

What flies (the onboard agent imports only this): :mod:`agents.guidance.networks` (the
actor), :mod:`agents.guidance.policy` (loading the shipped weights, ``act``) and
``weights/``. Everything else — the trainer, TD3, the replay buffer, the teachers, the
courses, the evaluations and the benches — is in :mod:`agents.guidance.training`, which
no runtime module imports.
"""
