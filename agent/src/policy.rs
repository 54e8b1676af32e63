//! The policy interface both agents run: an observation window in, an action chunk out.

/// A visuomotor policy: observation window in, action chunk out. Implemented by the diffusion policy (and, in
/// tests only, by doubles).
pub trait Policy<O, A>: Send {
    fn name(&self) -> String;
    /// Content hash of the checkpoint, reported in status and recordings.
    fn checkpoint_hash(&self) -> String;
    /// Observations per inference (paper: 2).
    fn obs_horizon(&self) -> usize;
    /// Actions executed from each chunk before re-planning (paper: 8).
    fn n_execute(&self) -> usize;
    /// Whether the policy is conditioned on `z_t`. Such a policy never runs without it: the side holds in
    /// safe-stop until `z_t` arrives (a zero embedding would be an input it never saw in training).
    fn needs_latent(&self) -> bool {
        false
    }
    /// Predicts a chunk whose first action belongs to the tick of the newest observation in `window`.
    fn infer(&mut self, window: &[O]) -> anyhow::Result<Vec<A>>;
    /// A new episode: restart whatever the policy carries from one inference to the next (a sampler's noise
    /// stream), so the episode plays as it would in a freshly started agent.
    fn new_episode(&mut self) {}
    /// A policy that must see every policy tick's observation, not only the windows it is asked to plan from
    /// (one half of a centralized policy, which plans both sides from both sides' latest observations),
    /// returns its observer here; the runner takes it once, at spawn, and calls it on its own thread, in
    /// order with its ticks.
    fn take_observer(&mut self) -> Option<Box<dyn TickObserver<O>>> {
        None
    }
}

/// Sees a side's observations as its runner takes them (on the runner's thread, synchronously), and its resets.
pub trait TickObserver<O>: Send {
    fn observe(&mut self, observation: &O);
    /// The runner forgot its history (a stop, or a new episode when `new_episode`).
    fn reset(&mut self, new_episode: bool);
}
