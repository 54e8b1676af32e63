//! Re-draw `loss.png` of checkpoint directories from their `loss.csv`:
//! `cargo run --release -p falcon-policy --example replot -- DIR...`.

fn main() -> anyhow::Result<()> {
    for dir in std::env::args().skip(1) {
        let dir = std::path::PathBuf::from(dir);
        let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("policy.json"))?)?;
        let side = if meta["side"] == "Arm" { falcon_policy::Side::Arm } else { falcon_policy::Side::Base };
        falcon_policy::train::replot(&dir, side)?;
        println!("{}", dir.join("loss.png").display());
    }
    Ok(())
}
