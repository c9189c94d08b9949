//! Robustness, round three (issue 26): nothing waits silently, nothing claims success that did
//! not happen. A named pipe inside an image folder hangs neither `larc run` nor `larc decode`
//! (they accept the same folders, with the same frames); `--engine ray --address` at a
//! listener that is not Ray fails within seconds saying so; `--ray-python` naming a program
//! that does nothing, or that never answers, fails saying what it waited for; a refused first
//! Ray run leaves no run folder (nor `RUN/.larc`). A Ray head killed mid-run is in `ray.rs`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Read;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use larc_e2e::*;

/// Runs `larc ARGS`; kills it and fails the test if it has not ended within `limit`.
fn bounded<S: AsRef<std::ffi::OsStr>>(args: &[S], limit: Duration) -> (Output, Duration) {
    let t = Instant::now();
    let mut child = Command::new(larc_bin())
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    loop {
        if child.try_wait().unwrap().is_some() {
            return (child.wait_with_output().unwrap(), t.elapsed());
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "larc hung for {limit:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn mkfifo(p: &Path) {
    assert!(Command::new("mkfifo").arg(p).status().unwrap().success());
}

/// A PNG of one grey level.
fn png(path: &Path, level: u8) {
    let img = image::GrayImage::from_fn(48, 32, |x, y| {
        image::Luma([level.wrapping_add((x * 5 + y * 3) as u8)])
    });
    img.save(path).unwrap();
}

/// Named pipes inside an image folder, with and without an image's name, and a pipe given as
/// the input itself: `larc decode` and `larc run` finish on the same frames (the pipes are not
/// frames; one named like an image is named in a warning), or refuse the pipe input naming it;
/// none of them waits for a writer that never comes.
#[test]
fn a_named_pipe_in_an_image_folder_hangs_neither_run_nor_decode() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for t in ["map", "query"] {
        let folder = dir.join(t);
        std::fs::create_dir(&folder).unwrap();
        for i in 0..6u8 {
            png(&folder.join(format!("{i:02}.png")), i * 20);
        }
        mkfifo(&folder.join("notes.fifo"));
        mkfifo(&folder.join("99.png"));
    }
    let limit = Duration::from_secs(120);
    let frames = dir.join("decoded.parquet");
    let (out, _) = bounded(
        &[
            "decode".as_ref(),
            dir.join("map").as_os_str(),
            "--out".as_ref(),
            frames.as_os_str(),
        ],
        limit,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "decode: {err}");
    assert!(
        err.contains("99.png") && err.contains("FIFO") && !err.contains("notes.fifo"),
        "the pipe named like an image is named, the other is not an image file: {err}"
    );
    assert_eq!(read_frames(&frames).1.len(), 6);
    let pipeline = dir.join("p.toml");
    std::fs::write(
        &pipeline,
        format!(
            "[inputs.map]\npath = \"{}\"\n[inputs.query]\npath = \"{}\"\n[roles]\nreference = [\"map\"]\nqueries = [\"query\"]\n",
            dir.join("map").display(),
            dir.join("query").display()
        ),
    )
    .unwrap();
    let run = dir.join("run");
    let (out, _) = bounded(
        &[
            "run".as_ref(),
            pipeline.as_os_str(),
            "--out".as_ref(),
            run.as_os_str(),
        ],
        limit,
    );
    assert!(
        out.status.success(),
        "run: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (_, a) = read_frames(&frames);
    let (_, b) = read_frames(&run.join("frames/map.parquet"));
    let data = |f: &[larc_schemas::frames::Frame]| -> Vec<Vec<u8>> {
        f.iter().map(|x| x.data.clone()).collect()
    };
    assert_eq!(data(&a), data(&b), "run and decode take the same frames");
    // A pipe as the input itself is refused, naming it, before anything waits on it.
    let pipe_input = dir.join("stream.mcap");
    mkfifo(&pipe_input);
    std::fs::write(
        &pipeline,
        format!(
            "[inputs.map]\npath = \"{}\"\n[inputs.query]\npath = \"{}\"\n[roles]\nreference = [\"map\"]\nqueries = [\"query\"]\n",
            pipe_input.display(),
            dir.join("query").display()
        ),
    )
    .unwrap();
    let (out, took) = bounded(
        &[
            "run".as_ref(),
            pipeline.as_os_str(),
            "--out".as_ref(),
            dir.join("refused").as_os_str(),
        ],
        limit,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("stream.mcap") && err.contains("FIFO") && took < Duration::from_secs(20),
        "{err}"
    );
    assert!(!dir.join("refused").exists());
}

/// The Python with Ray when there is one (the probe of a Ray address needs none), else python3.
fn python() -> String {
    let venv = std::env::var_os("LARC_RAY_VENV")
        .map(std::path::PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/larc/ray-2.61.0")));
    venv.map(|v| v.join("bin/python"))
        .filter(|p| p.is_file())
        .map_or_else(|| "python3".to_owned(), |p| p.display().to_string())
}

fn small_pipeline(dir: &Path) -> std::path::PathBuf {
    let folder = dir.join("frames");
    std::fs::create_dir_all(&folder).unwrap();
    for i in 0..4u8 {
        png(&folder.join(format!("{i}.png")), i * 40);
    }
    let p = dir.join("p.toml");
    std::fs::write(
        &p,
        format!(
            "[inputs.a]\npath = \"{0}\"\n[inputs.b]\npath = \"{0}\"\n[roles]\nreference = [\"a\"]\nqueries = [\"b\"]\n",
            folder.display()
        ),
    )
    .unwrap();
    p
}

/// `--address` at a listener that accepts connections and never answers, and at one that
/// answers with something else: the run fails within seconds saying the address is not a Ray
/// head; nothing is left of the run folder.
#[test]
fn a_ray_address_that_is_not_ray_fails_within_seconds_saying_so() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = small_pipeline(dir);
    for answer in [None, Some(b"HTTP/1.1 400 Bad Request\r\n\r\n".as_slice())] {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let address = listener.local_addr().unwrap().to_string();
        std::thread::spawn(move || {
            let mut held = Vec::new();
            for s in listener.incoming().flatten() {
                let mut s = s;
                if let Some(a) = answer {
                    let mut buf = [0u8; 64];
                    let _ = s.read(&mut buf);
                    let _ = std::io::Write::write_all(&mut s, a);
                }
                held.push(s);
            }
        });
        let out_dir = dir.join("run");
        let (out, took) = bounded(
            &[
                "run",
                pipeline.to_str().unwrap(),
                "--out",
                out_dir.to_str().unwrap(),
                "--engine",
                "ray",
                "--address",
                &address,
                "--ray-python",
                &python(),
            ],
            Duration::from_secs(120),
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success());
        assert!(
            err.contains(&address) && err.contains("is not a Ray head"),
            "{answer:?}: {err}"
        );
        assert!(took < Duration::from_secs(30), "{took:?}: {err}");
        assert!(!out_dir.exists(), "a refused first run left {out_dir:?}");
    }
}

/// `--ray-python` naming a program that does nothing (`true`) fails instead of reporting every
/// task finished; one that never answers fails after `--connect-timeout`, saying what it waited
/// for. Neither leaves a run folder.
#[test]
fn a_ray_python_that_does_nothing_or_never_answers_fails_saying_so() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = small_pipeline(dir);
    let silent = dir.join("silent.sh");
    std::fs::write(&silent, "#!/bin/sh\nexec sleep 600\n").unwrap();
    Command::new("chmod")
        .args(["+x", silent.to_str().unwrap()])
        .status()
        .unwrap();
    let out_dir = dir.join("run");
    let args = |python: &str, extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "run",
            pipeline.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
            "--engine",
            "ray",
            "--ray-python",
            python,
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        v.extend(extra.iter().map(|s| (*s).to_owned()));
        v
    };
    let (out, _) = bounded(&args("true", &[]), Duration::from_secs(60));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("exited without") && err.contains("no task was run"),
        "{err}"
    );
    assert!(!out_dir.exists());
    let (out, took) = bounded(
        &args(silent.to_str().unwrap(), &["--connect-timeout", "3"]),
        Duration::from_secs(60),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("did not start the run within 3 s") && err.contains("--connect-timeout"),
        "{err}"
    );
    assert!(took < Duration::from_secs(30), "{took:?}");
    assert!(!out_dir.exists());
}
