//! Dataset generation and the shard format: round trip, manifest, DAgger append, errors.

use std::path::Path;

use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::policy_input::{GRID_LEN, SIDE_LEN};
use uuv_lab::dataset::{
    DatasetError, GenerateEnv, Manifest, RoundConfig, generate_round, load_dataset, read_shard,
};
use uuv_lab::seeds;
use uuv_sonar::fls::SonarConfig;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn env() -> GenerateEnv {
    let vehicle = VehicleParams::load(&Path::new(ROOT).join(uuv_dynamics::DEFAULT_VEHICLE_PATH))
        .expect("vehicle preset");
    let control = ControllerConfig::load(&Path::new(ROOT).join(uuv_control::DEFAULT_CONTROL_PATH))
        .expect("controller config");
    GenerateEnv { vehicle, control, sonar: SonarConfig::default(), progress: false }
}

fn small(samples: usize) -> RoundConfig {
    RoundConfig { samples, shard_samples: 300, chunk_episodes: 2, ..RoundConfig::default() }
}

#[test]
fn expert_round_round_trips_through_shards_and_manifest() {
    let dir = tempfile::tempdir().unwrap();
    let env = env();
    let entry = generate_round(dir.path(), &small(700), &env).unwrap();
    assert_eq!(entry.round, 0);
    assert_eq!(entry.driver, "expert");
    assert_eq!(entry.samples, 700);
    // ~245 decisions per learning map: 700 samples need 3 maps, the last one cut short.
    assert_eq!(entry.episodes, 3);
    assert_eq!(entry.first_map_seed, seeds::learning_seed(0, 0, 0).unwrap());
    assert!(!seeds::is_eval_seed(entry.first_map_seed));
    // Outcomes count whole episodes (the third ran to its end; its tail was not stored).
    assert_eq!(entry.outcomes.get("reached"), Some(&3));

    let m = Manifest::load(dir.path()).unwrap();
    assert_eq!(m.samples, 700);
    assert_eq!(m.shards.iter().map(|s| s.samples).collect::<Vec<_>>(), vec![300, 300, 100]);
    assert_eq!((m.beams, m.history, m.side_len, m.label_len), (80, 10, 22, 2));

    let d = load_dataset(dir.path()).unwrap();
    assert_eq!(d.len(), 700);
    assert_eq!(d.grid.len(), 700 * GRID_LEN);
    assert_eq!(d.side.len(), 700 * SIDE_LEN);
    // Sample 0 is the first decision of map 0: a full-range start, zero feedback, the target
    // 1000 m dead ahead.
    assert_eq!(d.cycle[0], 0);
    assert_eq!(d.side[0], 0.0);
    assert!((d.side[1] - 1000.0).abs() < 1e-3);
    for t in 0..10 {
        assert_eq!(d.side[2 + 2 * t], 0.0);
        assert!((d.side[3 + 2 * t] - 4.115).abs() < 1e-3);
    }
    // The feedback of sample k+1 is sample k's label shifted in (the expert drove round 0).
    for k in 0..50 {
        let (a, b) = (k * SIDE_LEN, (k + 1) * SIDE_LEN);
        assert_eq!(d.side[b + 2 + 2 * 9], d.label[2 * k], "yaw feedback at {k}");
        assert_eq!(d.side[b + 3 + 2 * 9], d.label[2 * k + 1], "speed feedback at {k}");
        assert_eq!(&d.side[b + 2..b + 20], &d.side[a + 4..a + 22], "history shift at {k}");
        // The grid's newest column is the next scan; the older ones shift left.
        for beam in 0..80 {
            let g = |i: usize, t: usize| d.grid[i * GRID_LEN + beam * 10 + t];
            for t in 0..9 {
                assert_eq!(g(k + 1, t), g(k, t + 1));
            }
        }
    }
    // Labels stay within the CNN's default command limit (45 deg) at cruise speed.
    let limit = std::f32::consts::FRAC_PI_4 + 1e-6;
    assert!(d.label.chunks(2).all(|l| l[0].abs() <= limit && (l[1] - 4.115).abs() < 0.01));

    // Split: whole episodes in the test set, exactly the count asked for, disjoint seeds.
    let (train, test) = d.clone().split(100, 1);
    assert_eq!(test.len(), 100);
    let test_seed = test.map_seed[0];
    assert!(test.map_seed.iter().all(|&s| s == test_seed));
    assert!(train.map_seed.iter().all(|&s| s != test_seed));
    let kept = d.map_seed.iter().filter(|&&s| s != test_seed).count();
    assert_eq!(train.len(), kept);

    // Same inputs, same dataset, whatever the number of threads.
    let dir2 = tempfile::tempdir().unwrap();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    one.install(|| generate_round(dir2.path(), &small(700), &env)).unwrap();
    let d2 = load_dataset(dir2.path()).unwrap();
    assert!(d2 == d);
}

#[test]
fn rounds_append_with_new_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let env = env();
    generate_round(dir.path(), &small(120), &env).unwrap();
    let e = generate_round(dir.path(), &small(80), &env).unwrap();
    assert_eq!(e.round, 1);
    assert_eq!(e.first_map_seed, seeds::learning_seed(0, 1, 0).unwrap());
    let m = Manifest::load(dir.path()).unwrap();
    assert_eq!(m.rounds.len(), 2);
    assert_eq!(m.samples, 200);
    let d = load_dataset(dir.path()).unwrap();
    assert_eq!(d.round.iter().filter(|&&r| r == 1).count(), 80);
    assert!(d.map_seed[..120].iter().all(|&s| s == seeds::learning_seed(0, 0, 0).unwrap()));
}

#[test]
fn malformed_inputs_give_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let env = env();
    // A model for round 0 is refused.
    let cfg = RoundConfig { model: Some("models/none.safetensors".into()), ..small(10) };
    let e = generate_round(dir.path(), &cfg, &env).unwrap_err();
    assert!(matches!(e, DatasetError::Config { ref field, .. } if field == "model"), "{e}");
    // More moving obstacles than obstacles, or a non-finite speed, is refused.
    let cfg = RoundConfig { moving: 31, ..small(10) };
    let e = generate_round(dir.path(), &cfg, &env).unwrap_err();
    assert!(matches!(e, DatasetError::Config { ref field, .. } if field == "moving"), "{e}");
    let cfg = RoundConfig { moving: 3, moving_speed_mps: f64::NAN, ..small(10) };
    let e = generate_round(dir.path(), &cfg, &env).unwrap_err();
    assert!(
        matches!(e, DatasetError::Config { ref field, .. } if field == "moving_speed_mps"),
        "{e}"
    );

    generate_round(dir.path(), &small(50), &env).unwrap();
    let m = Manifest::load(dir.path()).unwrap();
    let shard = dir.path().join(&m.shards[0].file);

    // Wrong sample count in the manifest -> a shape error naming the shard and tensor.
    let e = read_shard(&shard, 49).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains(&m.shards[0].file) && msg.contains("grid"), "{msg}");

    // A NaN in a label -> NonFinite with its position.
    let bytes = std::fs::read(&shard).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let label = st.tensor("label").unwrap();
    let header = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let offset = label.data().as_ptr() as usize - bytes.as_ptr() as usize;
    assert!(offset >= header);
    let mut bad = bytes.clone();
    let at = offset + 4 * (2 * 7 + 1); // sample 7, element 1
    bad[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&shard, &bad).unwrap();
    match load_dataset(dir.path()).unwrap_err() {
        DatasetError::NonFinite { tensor, sample, element, .. } => {
            assert_eq!((tensor.as_str(), sample, element), ("label", 7, 1));
        }
        other => panic!("expected NonFinite, got {other}"),
    }

    // A truncated shard is not safetensors.
    std::fs::write(&shard, &bytes[..bytes.len() / 2]).unwrap();
    let e = load_dataset(dir.path()).unwrap_err();
    assert!(matches!(e, DatasetError::Shard { ref tensor, .. } if tensor == "header"), "{e}");

    // A manifest whose counts disagree with its shards.
    std::fs::write(&shard, &bytes).unwrap();
    let text = std::fs::read_to_string(dir.path().join("manifest.json")).unwrap();
    let broken = text.replacen("\"samples\": 50", "\"samples\": 51", 1);
    std::fs::write(dir.path().join("manifest.json"), broken).unwrap();
    let e = load_dataset(dir.path()).unwrap_err();
    assert!(matches!(e, DatasetError::Manifest { ref field, .. } if field == "samples"), "{e}");

    // A missing directory.
    let e = load_dataset(&dir.path().join("nope")).unwrap_err();
    assert!(e.to_string().contains("manifest.json"), "{e}");
}

#[test]
fn student_round_is_driven_by_the_model_and_labelled_by_the_expert() {
    use uuv_inference::engine::NetworkConfig;
    use uuv_inference::model::Model;
    let dir = tempfile::tempdir().unwrap();
    let env = env();
    generate_round(dir.path(), &small(100), &env).unwrap();
    let model_path = dir.path().join("student.safetensors");
    Model::random(NetworkConfig::default(), 3).unwrap().save(&model_path).unwrap();
    let cfg = RoundConfig { model: Some(model_path.clone()), beta: 0.5, ..small(150) };
    let e = generate_round(dir.path(), &cfg, &env).unwrap();
    assert_eq!((e.round, e.driver.as_str(), e.samples), (1, "student", 150));
    assert_eq!(e.model_fnv1a64.as_ref().map(|h| h.len()), Some(16));
    let d = load_dataset(dir.path()).unwrap();
    assert_eq!(d.len(), 250);
    // In the student round the fed-back (executed) command and the expert's label of the
    // previous decision differ somewhere: the untrained student drove part of the time.
    let mut differ = 0;
    for k in 100..249 {
        if d.map_seed[k + 1] != d.map_seed[k] {
            continue;
        }
        let fed = &d.side[(k + 1) * SIDE_LEN + 20..(k + 1) * SIDE_LEN + 22];
        if fed != &d.label[2 * k..2 * k + 2] {
            differ += 1;
        }
    }
    assert!(differ > 10, "only {differ} student decisions");
    // Re-running the same round configuration on a fresh copy gives the same samples.
    let dir2 = tempfile::tempdir().unwrap();
    generate_round(dir2.path(), &small(100), &env).unwrap();
    generate_round(dir2.path(), &cfg, &env).unwrap();
    assert!(load_dataset(dir2.path()).unwrap() == d);
}

#[test]
fn dagger_loop_retrains_between_rounds() {
    use uuv_inference::engine::NetworkConfig;
    use uuv_inference::model::Model;
    let dir = tempfile::tempdir().unwrap();
    let env = env();
    let mut calls = Vec::new();
    let mut retrain = |round: u32,
                       d: &Path|
     -> Result<std::path::PathBuf, Box<dyn std::error::Error + Send + Sync>> {
        // A real caller trains on `d`; here: check the data is there, write a fresh model.
        let data = load_dataset(d)?;
        calls.push((round, data.len()));
        let p = d.join(format!("student{round}.safetensors"));
        Model::random(NetworkConfig::default(), round as u64).unwrap().save(&p)?;
        Ok(p)
    };
    let entries =
        uuv_lab::dataset::generate_dagger(dir.path(), &small(60), &env, 3, &mut retrain).unwrap();
    assert_eq!(calls, vec![(0, 60), (1, 120)]);
    let drivers: Vec<&str> = entries.iter().map(|e| e.driver.as_str()).collect();
    assert_eq!(drivers, vec!["expert", "student", "student"]);
    assert_ne!(entries[1].model_fnv1a64, entries[2].model_fnv1a64);
    assert_eq!(load_dataset(dir.path()).unwrap().len(), 180);
}

#[test]
fn dynamic_rounds_record_their_maps_and_differ_from_static_ones() {
    let env = env();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let stat = RoundConfig { obstacles: 60, ..small(200) };
    let dynamic = RoundConfig { moving: 30, ..stat.clone() };
    generate_round(a.path(), &stat, &env).unwrap();
    generate_round(b.path(), &dynamic, &env).unwrap();
    let m = Manifest::load(b.path()).unwrap();
    assert_eq!((m.rounds[0].config.obstacles, m.rounds[0].config.moving), (60, 30));
    // Same map seeds, same rectangles, but moving ones: the recorded scans differ.
    let (da, db) = (load_dataset(a.path()).unwrap(), load_dataset(b.path()).unwrap());
    assert_eq!(da.len(), db.len());
    assert_ne!(da.grid, db.grid);
    // A manifest written before the field existed still loads (static maps).
    let text = std::fs::read_to_string(a.path().join("manifest.json")).unwrap();
    let old = text
        .replace("\"moving\": 0,", "")
        .replace(&format!("\"moving_speed_mps\": {},", uuv_sonar::scenario::EIGHT_KNOTS_MPS), "");
    assert_ne!(old, text, "the fields were present");
    std::fs::write(a.path().join("manifest.json"), old).unwrap();
    assert_eq!(Manifest::load(a.path()).unwrap().rounds[0].config.moving, 0);
}
