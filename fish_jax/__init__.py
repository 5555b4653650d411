"""fish_jax: FISH's algorithm pieces as pure JAX functions (never imports envs/ or experiments/).

Modules: encoder (paper CNN, random shift), bc (phase-1 pretraining), base (open-loop,
kNN-LWR VINN, BC), ot (Sinkhorn OT rewards), replay (episode n-step buffer), ddpg
(residual agent), train (make_train: the whole FISH program).
"""
