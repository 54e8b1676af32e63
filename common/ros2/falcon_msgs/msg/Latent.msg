# The shared latent z_t = [h_t, rho_t, p_t] the coordinator publishes (falcon_common::msg::Latent).
uint64 seq
# Coordinator clock at the observation the latent was computed from, nanoseconds.
uint64 stamp_ns
string task_id
# Content hash of the coordinator checkpoint that produced it.
string model_hash
# Global embedding h_t (512 values).
float32[] h
# Phase belief rho_t: one probability per language-defined phase, summing to 1.
float32[] rho
# Task progress p_t in [0, 1].
float32 progress
