//! `uuv-lab infer`: JSON lines through the real binary, against the library's forward pass.

use std::io::Write;
use std::process::{Command, Stdio};

use uuv_inference::{Model, NetworkConfig};

fn request(seed: u32) -> (String, Vec<f32>, Vec<f32>) {
    let sonar: Vec<Vec<f32>> = (0..10)
        .map(|t| {
            (0..80).map(|b| ((b * 7 + t * 13 + seed as usize * 5) % 120) as f32 + 0.5).collect()
        })
        .collect();
    let feedback: Vec<[f32; 2]> =
        (0..10).map(|t| [0.01 * t as f32 - 0.03, 3.5 + 0.05 * seed as f32]).collect();
    let (bearing, dist) = (0.3 - 0.1 * seed as f32, 400.0 + seed as f32);
    let mut grid = vec![0.0; 800];
    for t in 0..10 {
        for b in 0..80 {
            grid[b * 10 + t] = sonar[t][b];
        }
    }
    let mut side = vec![bearing, dist];
    for p in &feedback {
        side.extend_from_slice(p);
    }
    let line = serde_json::json!({
        "sonar_m": sonar, "target_bearing_rad": bearing, "target_distance_m": dist, "feedback": feedback
    })
    .to_string();
    (line, grid, side)
}

#[test]
fn infer_answers_good_lines_and_names_bad_ones() {
    let dir = std::env::temp_dir().join(format!("uuv-lab-infer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let model = Model::random(NetworkConfig::default(), 21).unwrap();
    model.save(&path).unwrap();

    let (l1, g1, s1) = request(1);
    let (l3, g3, s3) = request(3);
    let bad_len =
        l1.replace("\"target_distance_m\"", "\"feedback_extra\": 1, \"target_distance_m\"");
    let input = format!("{l1}\n{{\"sonar_m\": [[1.0]]}}\n\n{l3}\nnot json\n{bad_len}\n");
    let mut child = Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(["infer", "--model"])
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8(out.stdout).unwrap();
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success(), "bad lines must give a non-zero exit");
    assert!(stderr.contains("line 2:"), "{stderr}");
    assert!(stderr.contains("line 5:"), "{stderr}");
    assert!(stderr.contains("line 6:") && stderr.contains("feedback_extra"), "{stderr}");
    assert!(!stderr.contains("line 3:") && !stderr.contains("line 4:"), "{stderr}");
    let lines: Vec<serde_json::Value> =
        stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2, "{stdout}");
    let mut ws = model.workspace();
    for (v, (g, s)) in lines.iter().zip([(g1, s1), (g3, s3)]) {
        let mut want = [0.0f32; 2];
        model.forward(&mut ws, &g, &s, &mut want);
        assert_eq!(v["yaw_delta_rad"].as_f64().unwrap() as f32, want[0]);
        assert_eq!(v["speed_mps"].as_f64().unwrap() as f32, want[1]);
    }
    // the two good lines differ, so the model really read them
    assert_ne!(lines[0], lines[1]);

    // all-good input: exit 0
    let mut child = Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(["infer", "--model"])
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(format!("{l1}\n").as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // missing model file: clear error naming the file
    let out = Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(["infer", "--model"])
        .arg(dir.join("absent.safetensors"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("absent.safetensors"));
    std::fs::remove_dir_all(&dir).ok();
}
