"""GoalLadder's own parts (paper section 3.2).

- ``elo``: expected score and the zero-sum ELO update (3.2.2, A.3).
- ``goal_buffer``: candidate goals, discovery, ranking, pruning, one feedback session (3.2.1-2).
- ``vae``: the convolutional VAE and its trainer (3.2.3, A.2).
- ``latent_reward``: latent distance to the target and its normalised reward (3.2.3, A.3).

Import the submodules directly; this package imports nothing so that the torch-free parts
(ELO, goal buffer) load without torch.
"""
