"""Learned guidance, the training side: everything the onboard agent does not fly.

The shipped recipe (:mod:`.train`: DAgger BC of the blend teacher, critic pre-training, TD3
with the APF reward), its pieces (:mod:`.actor_critic`, :mod:`.td3`, :mod:`.replay`, :mod:`.teacher`,
:mod:`.envs`), model selection (:mod:`.select`), the courses (:mod:`.courses`), the
evaluations of the bare policy (:mod:`.evaluate`) and of the deployed stack
(:mod:`.deployed`), and the forward-pass bench (:mod:`.bench_policy`). It imports the
runtime package (:mod:`agents.guidance.networks`, :mod:`agents.guidance.policy`), never
the other way round.
"""
