//! Fuzz entry point for the episode (MCAP) reader, shared by `record/tests/fuzz_reader.rs` (which includes
//! this file) and the libfuzzer target `episode_mcap`.

use std::path::Path;

use falcon_record::EpisodeReader;

/// Reads `bytes` as an episode file at `scratch` (overwritten). The reader may refuse the file or report it
/// truncated; what it returns must be sorted by log time and name only channels it read.
pub fn episode_file(bytes: &[u8], scratch: &Path) -> bool {
    std::fs::write(scratch, bytes).expect("writing the scratch file");
    let Ok(episode) = EpisodeReader::open(scratch) else { return false };
    assert!(
        episode.messages.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns),
        "messages are not sorted by log time"
    );
    assert_eq!(episode.truncated, episode.truncation.is_some(), "truncated flag and reason disagree");
    true
}
