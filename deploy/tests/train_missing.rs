//! `falcon eval --train-into`'s collection step with the real `falcon collect`: a set is collected whole into
//! `<set>.partial` and renamed, an interrupted one starts over, a whole one is left alone and one with the wrong
//! number of episodes is refused.

use std::path::{Path, PathBuf};

use falcon_deploy::train_missing::{Recipes, Runner};

fn episodes(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files
}

#[test]
fn a_demonstration_set_is_collected_once_whole_and_an_interrupted_one_again() {
    let tmp = tempfile::tempdir().unwrap();
    let set = tmp.path().join("demos/t2-tiny").display().to_string();
    let command = format!("falcon collect --task t2 --episodes 2 --image-size 16 --out {set}");
    let recipes = Recipes::parse(&serde_json::json!({ "collect": { &set: &command } }).to_string()).unwrap();
    let runner = Runner { falcon: PathBuf::from(env!("CARGO_BIN_EXE_falcon")), recipes };

    // What an interrupted collection left: a partial directory with a truncated episode.
    let partial = PathBuf::from(format!("{set}.partial"));
    std::fs::create_dir_all(&partial).unwrap();
    std::fs::write(partial.join("episode_9999.mcap"), b"truncated").unwrap();

    runner.collect(&set).unwrap();
    assert!(!partial.exists(), "the partial directory is renamed into place");
    let files = episodes(Path::new(&set));
    assert_eq!(files.len(), 2, "{files:?}");
    let written = std::fs::metadata(&files[0]).unwrap().modified().unwrap();

    // Whole: nothing is collected again.
    runner.collect(&set).unwrap();
    assert_eq!(std::fs::metadata(&files[0]).unwrap().modified().unwrap(), written);

    // Not whole (an episode lost): refused with the command that collects it, nothing deleted.
    std::fs::remove_file(&files[1]).unwrap();
    let err = runner.collect(&set).unwrap_err().to_string();
    assert!(err.contains("holds 1 episodes where its recipe records 2") && err.contains(&command), "{err}");
    assert_eq!(episodes(Path::new(&set)).len(), 1);

    // A set no recipe knows is named with the known ones.
    let err = runner.collect("demos/none").unwrap_err().to_string();
    assert!(err.contains("`demos/none`") && err.contains(&set), "{err}");
}
