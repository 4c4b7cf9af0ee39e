//! `microsteer serve` as a child process, for tests that need the real command (its config
//! loading, its first log line, a camera it opens itself): started on port 0, its address read
//! from what it prints, plain HTTP/1.1 to it, stopped on drop.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};

use serde_json::Value;

pub struct Served {
    pub child: Child,
    pub addr: String,
    /// Everything it wrote so far: what it prints (stdout) and its log (stderr: `tracing`
    /// writes there, through the log queue, `cli::log_writer`).
    pub stdout: Arc<Mutex<String>>,
    pub stderr: Arc<Mutex<String>>,
}

/// Copy a child's pipe into `sink` on a thread of its own.
pub fn drain(mut from: impl Read + Send + 'static, sink: Arc<Mutex<String>>) {
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = from.read(&mut buf) {
            if n == 0 {
                break;
            }
            sink.lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    });
}

impl Served {
    /// `binary serve --bind 127.0.0.1:0` with `args` before `serve` (e.g. `--config FILE`), in
    /// `dir`, with `env` on top of this process's environment; returns once it printed its
    /// address.
    pub fn start(binary: &Path, args: &[&str], dir: &Path, env: &[(&str, &str)]) -> Served {
        let mut child = Command::new(binary)
            .args(args)
            .args(["serve", "--bind", "127.0.0.1:0"])
            .current_dir(dir)
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("run {}: {e}", binary.display()));
        let stderr = Arc::new(Mutex::new(String::new()));
        drain(child.stderr.take().unwrap(), stderr.clone());
        let stdout = Arc::new(Mutex::new(String::new()));
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut addr = None;
        let mut line = String::new();
        while addr.is_none() {
            line.clear();
            if out.read_line(&mut line).unwrap_or(0) == 0 {
                let _ = child.wait();
                panic!(
                    "serve ended early: {}{}",
                    stdout.lock().unwrap(),
                    stderr.lock().unwrap()
                );
            }
            stdout.lock().unwrap().push_str(&line);
            if let Some(rest) = line.split("dashboard (viewers):").nth(1) {
                addr = Some(
                    rest.trim()
                        .trim_start_matches("http://")
                        .trim_end_matches('/')
                        .to_string(),
                );
            }
        }
        drain(out, stdout.clone());
        Served {
            child,
            addr: addr.unwrap(),
            stdout,
            stderr,
        }
    }

    /// GET `path`: the status, the headers and the body as text (`0` when the connection
    /// failed).
    pub fn get(&self, path: &str) -> (u16, String, String) {
        let Ok(mut s) = TcpStream::connect(&self.addr) else {
            return (0, String::new(), String::new());
        };
        let req = format!(
            "GET {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
            self.addr
        );
        if s.write_all(req.as_bytes()).is_err() {
            return (0, String::new(), String::new());
        }
        let mut raw = Vec::new();
        let _ = s.read_to_end(&mut raw);
        let text = String::from_utf8_lossy(&raw).into_owned();
        let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
        let code = head
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        (code, head.to_string(), body.to_string())
    }

    /// GET `path` as JSON (`Null` when it is not).
    pub fn get_json(&self, path: &str) -> (u16, Value) {
        let (code, _, body) = self.get(path);
        (code, serde_json::from_str(&body).unwrap_or(Value::Null))
    }

    /// What it printed so far (stdout), then its log (stderr).
    pub fn log(&self) -> String {
        let out = self.stdout.lock().unwrap().clone();
        out + &self.stderr.lock().unwrap()
    }

    /// The first line of its log (stderr), once there is one.
    pub fn first_log_line(&self) -> Option<String> {
        self.stderr
            .lock()
            .unwrap()
            .lines()
            .next()
            .map(str::to_string)
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
