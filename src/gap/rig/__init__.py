"""RIG (Nair et al. 2018), the model-free baseline: SAC in a VAE's latent space with goals
imagined from the VAE's prior. `gap train --model rig` trains it, `gap eval` evaluates it.

Modules: `config` (RigConfig and presets), `latent` (encoding, prior, reward), `env` (the
latent goal env over worker processes), `buffer` (relabelling with prior goals), `sac`
(SB3's SAC set up for RIG), `callbacks` (progress, evaluation, checkpoints), `checkpoint`,
`train` (the run directory and the loop) and `policy` (a trained policy as a planner).
"""
