"""Planning: the cross-entropy method over action sequences (`cem`), latent MPC with a
trained model (`latent_mpc`), CEM in the true simulator (`oracle`) and the MPC episode
loop (`episodes`)."""
