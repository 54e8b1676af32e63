//! The diffusion policy shared by the arm agent, the base agent and the baselines.
