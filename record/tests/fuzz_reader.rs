//! Property tests for the episode reader on hostile files: arbitrary bytes, every truncation of a valid episode
//! and bit flips. The reader must never panic, must keep its heap within a few times the file, and must report
//! every file short of the complete one as truncated (or refuse it).
//!
//! Case counts are small so this runs in a few seconds under `cargo test`; set `FALCON_FUZZ_CASES` to run
//! longer. The same entry point drives the libfuzzer target `episode_mcap` in `fuzz/` (see fuzz/README.md).

mod common;

#[path = "../../fuzz/src/episode.rs"]
mod episode;
#[path = "../../fuzz/src/heap.rs"]
mod heap;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::*;
use falcon_common::codec::{encode, MessageKind};
use falcon_common::msg::Camera;
use falcon_common::Keys;
use falcon_record::{EpisodeMeta, EpisodeReader, EpisodeWriter};
use proptest::prelude::*;
use proptest::test_runner::Config as ProptestConfig;

/// The heap reading a file of `len` bytes may take: a few copies of the file (read, payloads), one chunk
/// buffer of at most the largest chunk the writer makes (whatever a corrupt header claims) and zstd's context.
fn heap_budget(len: usize) -> usize {
    16 * len + largest_chunk() + (4 << 20)
}

fn largest_chunk() -> usize {
    2 * falcon_record::CHUNK_MAX_BYTES + <falcon_common::msg::CameraFrame as falcon_common::WireMessage>::MAX_BYTES
}

/// Reads `bytes` as an episode at `scratch`, checking the heap it took; returns whether it was accepted.
fn read_checked(bytes: &[u8], scratch: &Path) -> bool {
    let (accepted, peak) = heap::peak_heap(|| episode::episode_file(bytes, scratch));
    assert!(peak <= heap_budget(bytes.len()), "{peak} heap bytes to read a {}-byte file", bytes.len());
    accepted
}

fn cases(default: u32) -> ProptestConfig {
    let n = std::env::var("FALCON_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    ProptestConfig { cases: n, failure_persistence: None, ..ProptestConfig::default() }
}

fn scratch(name: &str) -> PathBuf {
    temp_dir(&format!("fuzz-{name}")).join("episode.mcap")
}

/// A complete episode of three chunks (and its message count), written once for all tests.
fn valid_episode() -> &'static (Vec<u8>, usize) {
    static FILE: OnceLock<(Vec<u8>, usize)> = OnceLock::new();
    FILE.get_or_init(|| {
        let path = temp_dir("fuzz-valid").join("ep.mcap");
        let keys = Keys::new("go2").unwrap();
        let meta =
            EpisodeMeta { episode_id: 3, task_id: "t1".into(), seed: 1, region: "center".into(), ..Default::default() };
        let mut w = EpisodeWriter::create(&path, &meta).unwrap();
        let mut n = 0;
        for i in 0..30u64 {
            w.write(&keys.base_state(), MessageKind::BaseState, i * 1000, &encode(&base_state(i)).unwrap()).unwrap();
            n += 1;
            if i % 10 == 0 {
                w.write(&keys.latent(), MessageKind::Latent, i * 1000 + 1, &encode(&latent(i)).unwrap()).unwrap();
                w.write(
                    &keys.camera(Camera::Wrist),
                    MessageKind::CameraFrame,
                    i * 1000 + 2,
                    &encode(&frame(i, 8)).unwrap(),
                )
                .unwrap();
                n += 2;
            }
            if i % 12 == 11 {
                w.flush().unwrap();
            }
        }
        w.finish().unwrap();
        (std::fs::read(&path).unwrap(), n)
    })
}

proptest! {
    #![proptest_config(cases(128))]

    #[test]
    fn arbitrary_bytes_never_panic(mcap_magic in any::<bool>(), bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let mut file = if mcap_magic { b"\x89MCAP0\r\n".to_vec() } else { Vec::new() };
        file.extend_from_slice(&bytes);
        read_checked(&file, &scratch("arbitrary"));
    }

    #[test]
    fn every_truncation_is_refused_or_reported_truncated(cut in any::<prop::sample::Index>()) {
        let (file, n) = valid_episode();
        let len = cut.index(file.len());
        let path = scratch("truncation");
        if read_checked(&file[..len], &path) {
            let ep = EpisodeReader::open(&path).unwrap();
            prop_assert!(ep.truncated, "a {len}-byte prefix of a {}-byte file read as complete", file.len());
            prop_assert!(ep.messages.len() <= *n);
        }
    }

    #[test]
    fn bit_flipped_files_never_panic(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        let mut file = valid_episode().0.clone();
        for (pos, mask) in flips {
            let i = pos % file.len();
            file[i] ^= if mask == 0 { 0x80 } else { mask };
        }
        let path = scratch("flips");
        if read_checked(&file, &path) {
            // Chunks are CRC-checked: whatever is read is a subset of what was written.
            let ep = EpisodeReader::open(&path).unwrap();
            prop_assert!(ep.messages.len() <= valid_episode().1, "{} messages", ep.messages.len());
        }
    }
}

#[test]
fn the_valid_episode_reads_complete_so_the_properties_can_fail() {
    let (file, n) = valid_episode();
    let path = scratch("complete");
    assert!(read_checked(file, &path));
    let ep = EpisodeReader::open(&path).unwrap();
    assert!(!ep.truncated, "{:?}", ep.truncation);
    assert_eq!((ep.messages.len(), ep.chunks), (*n, 3));
}

/// Body offset of the first Chunk record's `uncompressed_size` in an MCAP file.
fn first_chunk_uncompressed_size_at(file: &[u8]) -> usize {
    const CHUNK_OPCODE: u8 = 0x06;
    let mut at = 8; // magic
    loop {
        let len = u64::from_le_bytes(file[at + 1..at + 9].try_into().unwrap()) as usize;
        if file[at] == CHUNK_OPCODE {
            // opcode, record length, message_start_time, message_end_time, then uncompressed_size.
            return at + 1 + 8 + 8 + 8;
        }
        at += 1 + 8 + len;
    }
}

/// Found by `bit_flipped_files_never_panic`: one flipped bit in a chunk's uncompressed size made the mcap chunk
/// reader reserve that many bytes up front ("memory allocation of 8551139696287762760 bytes failed", abort).
#[test]
fn a_chunk_claiming_a_huge_uncompressed_size_is_refused_without_allocating_it() {
    let (valid, _) = valid_episode();
    let at = first_chunk_uncompressed_size_at(valid);
    let real = u64::from_le_bytes(valid[at..at + 8].try_into().unwrap());
    assert!(real > 0 && real < 1 << 20, "found {real}: not a chunk header");
    for claim in [real ^ (1 << 62), real ^ (1 << 30), largest_chunk() as u64 + 1] {
        let mut file = valid.clone();
        file[at..at + 8].copy_from_slice(&claim.to_le_bytes());
        let path = scratch("huge-chunk");
        assert!(read_checked(&file, &path), "metadata comes before the chunk: the file still opens");
        let ep = EpisodeReader::open(&path).unwrap();
        assert!(
            ep.truncated && ep.truncation.as_deref().unwrap_or("").contains("damaged chunk"),
            "{:?}",
            ep.truncation
        );
        assert_eq!(ep.chunks, 0);
    }
}

/// Found by `bit_flipped_files_never_panic` once chunk sizes were bounded: mcap parses strings through binrw,
/// which reserves a string's claimed u32 length before reading it (1.6 GB for a 7.8 KB file).
#[test]
fn a_record_string_claiming_gigabytes_is_refused_without_reserving_them() {
    const METADATA_OPCODE: u8 = 0x0C;
    let (valid, _) = valid_episode();
    let mut at = 8;
    while valid[at] != METADATA_OPCODE {
        at += 1 + 8 + u64::from_le_bytes(valid[at + 1..at + 9].try_into().unwrap()) as usize;
    }
    let name_len = at + 1 + 8;
    assert_eq!(&valid[name_len..name_len + 4], &(falcon_record::METADATA_NAME.len() as u32).to_le_bytes());
    let mut file = valid.clone();
    file[name_len..name_len + 4].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
    let path = scratch("huge-string");
    assert!(!read_checked(&file, &path), "a file whose metadata cannot be read is refused");
    let err = EpisodeReader::open(&path).unwrap_err().to_string();
    assert!(err.contains("metadata"), "{err}");
}
