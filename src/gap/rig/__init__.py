"""RIG (Nair et al. 2018), the model-free baseline: SAC in a VAE's latent space with goals
imagined from the VAE's prior. `gap train --model rig` trains it, `gap eval` evaluates it."""
