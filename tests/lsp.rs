//! `eelc lsp` end to end: a scripted Language Server Protocol session over the server's
//! standard input and output (`Content-Length` framed JSON-RPC): initialize, open a
//! broken file and expect its diagnostics at the right range, hover a name for its unit
//! and shape, go to definitions (in the file and in a used file), complete operator
//! names, fix the file, format it, shut down and exit. Every wait has a timeout, and the
//! server is killed if the test fails, so a misbehaving server fails the test instead of
//! hanging it.

use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

const TIMEOUT: Duration = Duration::from_secs(60);

struct Session {
    child: Child,
    stdin: Option<ChildStdin>,
    messages: Receiver<Value>,
    /// Messages received but not yet asked for.
    pending: Vec<Value>,
    next_id: i64,
}

impl Drop for Session {
    fn drop(&mut self) {
        // After a failure: never leave the server running.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Reads `Content-Length` framed messages until the stream ends.
fn read_messages(out: impl Read, tx: std::sync::mpsc::Sender<Value>) {
    let mut r = BufReader::new(out);
    loop {
        let mut len = None;
        loop {
            let mut line = String::new();
            match r.read_line(&mut line) {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
            let line = line.trim_end();
            if line.is_empty() {
                break;
            }
            if let Some(v) = line.strip_prefix("Content-Length:") {
                len = v.trim().parse::<usize>().ok();
            }
        }
        let Some(len) = len else { return };
        let mut body = vec![0; len];
        if r.read_exact(&mut body).is_err() {
            return;
        }
        let Ok(v) = serde_json::from_slice::<Value>(&body) else {
            return;
        };
        if tx.send(v).is_err() {
            return;
        }
    }
}

impl Session {
    fn start() -> Session {
        let mut child = Command::new(env!("CARGO_BIN_EXE_eelc"))
            .arg("lsp")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("eelc lsp starts");
        let stdout = child.stdout.take().unwrap();
        let stdin = child.stdin.take();
        let (tx, rx) = channel();
        std::thread::spawn(move || read_messages(stdout, tx));
        Session {
            child,
            stdin,
            messages: rx,
            pending: Vec::new(),
            next_id: 1,
        }
    }

    fn send(&mut self, msg: Value) {
        let body = msg.to_string();
        let stdin = self.stdin.as_mut().expect("stdin open");
        write!(stdin, "Content-Length: {}\r\n\r\n{body}", body.len()).unwrap();
        stdin.flush().unwrap();
    }

    fn send_raw(&mut self, body: &str) {
        let stdin = self.stdin.as_mut().expect("stdin open");
        write!(stdin, "Content-Length: {}\r\n\r\n{body}", body.len()).unwrap();
        stdin.flush().unwrap();
    }

    fn notify(&mut self, method: &str, params: Value) {
        self.send(json!({"jsonrpc": "2.0", "method": method, "params": params}));
    }

    /// The first message that `pred` accepts (others are kept for later waits), within
    /// the timeout.
    fn wait_for(&mut self, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        if let Some(i) = self.pending.iter().position(&pred) {
            return self.pending.remove(i);
        }
        let deadline = Instant::now() + TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.messages.recv_timeout(left) {
                Ok(v) if pred(&v) => return v,
                Ok(v) => self.pending.push(v),
                Err(RecvTimeoutError::Timeout) => panic!("timed out waiting for {what}"),
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("the server closed its output while waiting for {what}")
                }
            }
        }
    }

    /// Sends a request and returns its response's `result` (panics on an error).
    fn request(&mut self, method: &str, params: Value) -> Value {
        let r = self.request_raw(method, params);
        assert!(r.get("error").is_none(), "{method} failed: {r}");
        r["result"].clone()
    }

    fn request_raw(&mut self, method: &str, params: Value) -> Value {
        let id = self.next_id;
        self.next_id += 1;
        self.send(json!({"jsonrpc": "2.0", "id": id, "method": method, "params": params}));
        self.wait_for(&format!("the response to {method}"), |v| {
            v["id"] == json!(id) && v.get("method").is_none()
        })
    }

    fn diagnostics_for(&mut self, uri: &str) -> Vec<Value> {
        let v = self.wait_for(&format!("diagnostics of {uri}"), |v| {
            v["method"] == "textDocument/publishDiagnostics" && v["params"]["uri"] == uri
        });
        v["params"]["diagnostics"]
            .as_array()
            .cloned()
            .unwrap_or_default()
    }
}

fn uri_of(p: &std::path::Path) -> String {
    format!("file://{}", p.display())
}

fn pos(line: u32, character: u32) -> Value {
    json!({"line": line, "character": character})
}

fn range(v: &Value) -> (u64, u64, u64, u64) {
    let r = &v["range"];
    (
        r["start"]["line"].as_u64().unwrap(),
        r["start"]["character"].as_u64().unwrap(),
        r["end"]["line"].as_u64().unwrap(),
        r["end"]["character"].as_u64().unwrap(),
    )
}

#[test]
fn scripted_session() {
    let dir = std::env::temp_dir().join(format!("eel-lsp-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dir = dir.canonicalize().unwrap();
    std::fs::write(
        dir.join("consts.eel"),
        "# Gravity at sea level.\nparam g = 9.81 [m/s^2]\nlet bad = g + 1 [s]\n",
    )
    .unwrap();
    let main = dir.join("main.eel");
    let uri = uri_of(&main);
    let lib_uri = uri_of(&dir.join("consts.eel"));
    // Line 3: `µ` is one UTF-16 unit and two bytes; `mas` is characters 17..20.
    let broken = "use \"consts.eel\"\n# Three lengths.\nparam L[3] = 2 [m]\nlet y = 1 [µm] * mas * L\nreport y, g\n";
    std::fs::write(&main, broken).unwrap();

    let mut s = Session::start();
    let init = s.request(
        "initialize",
        json!({"processId": null, "rootUri": uri_of(&dir), "capabilities": {}}),
    );
    assert_eq!(init["capabilities"]["hoverProvider"], json!(true), "{init}");
    assert_eq!(init["capabilities"]["definitionProvider"], json!(true));
    s.notify("initialized", json!({}));

    // A payload that is not JSON is skipped, an unknown request is an error response,
    // a request with bad parameters too: the server carries on.
    s.send_raw("{not json");
    let r = s.request_raw("eel/nothing", json!({}));
    assert!(r.get("error").is_some(), "{r}");
    let r = s.request_raw("textDocument/hover", json!({"bogus": 1}));
    assert!(r.get("error").is_some(), "{r}");

    s.notify(
        "textDocument/didOpen",
        json!({"textDocument": {"uri": uri, "languageId": "eel", "version": 1, "text": broken}}),
    );
    let diags = s.diagnostics_for(&uri);
    assert_eq!(diags.len(), 1, "{diags:?}");
    assert!(
        diags[0]["message"]
            .as_str()
            .unwrap()
            .starts_with("unknown name `mas`"),
        "{diags:?}"
    );
    assert_eq!(range(&diags[0]), (3, 17, 3, 20), "{diags:?}");
    assert_eq!(diags[0]["severity"], json!(1));
    // The used file's error is published at the used file.
    let lib = s.diagnostics_for(&lib_uri);
    assert_eq!(lib.len(), 1, "{lib:?}");
    assert!(
        lib[0]["message"]
            .as_str()
            .unwrap()
            .contains("unit mismatch")
    );
    assert_eq!(range(&lib[0]).0, 2);

    // Hover: the shape, unit and doc comment of a parameter.
    let h = s.request(
        "textDocument/hover",
        json!({"textDocument": {"uri": uri}, "position": pos(3, 24)}),
    );
    let text = h["contents"]["value"].as_str().unwrap();
    assert!(text.contains("param `L`"), "{text}");
    assert!(text.contains("shape `[3]` · unit `m`"), "{text}");
    assert!(text.contains("Three lengths."), "{text}");
    assert_eq!(range(&h), (3, 23, 3, 24));
    // ... of a name of the used file, and of an operator.
    let h = s.request(
        "textDocument/hover",
        json!({"textDocument": {"uri": uri}, "position": pos(4, 10)}),
    );
    let text = h["contents"]["value"].as_str().unwrap();
    assert!(
        text.contains("unit `m/s^2`") && text.contains("Gravity"),
        "{text}"
    );
    // Nothing to say about a keyword.
    let h = s.request(
        "textDocument/hover",
        json!({"textDocument": {"uri": uri}, "position": pos(4, 2)}),
    );
    assert!(h.is_null(), "{h}");

    // Definition in the file, and across the `use`.
    let d = s.request(
        "textDocument/definition",
        json!({"textDocument": {"uri": uri}, "position": pos(3, 23)}),
    );
    assert_eq!(d["uri"], json!(uri), "{d}");
    assert_eq!(range(&d), (2, 6, 2, 7));
    let d = s.request(
        "textDocument/definition",
        json!({"textDocument": {"uri": uri}, "position": pos(4, 10)}),
    );
    assert_eq!(d["uri"], json!(lib_uri), "{d}");
    assert_eq!(range(&d), (1, 6, 1, 7));

    // Completion offers the registry's operators and the file's names.
    let c = s.request(
        "textDocument/completion",
        json!({"textDocument": {"uri": uri}, "position": pos(3, 8)}),
    );
    let labels: Vec<&str> = c
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|i| i["label"].as_str())
        .collect();
    for want in ["sin", "beam.static", "L", "g"] {
        assert!(labels.contains(&want), "{want} not in {labels:?}");
    }

    // A syntax error, then the fix: the diagnostics follow the text.
    s.notify(
        "textDocument/didChange",
        json!({"textDocument": {"uri": uri, "version": 2},
               "contentChanges": [{"text": "param x = (1 +\n"}]}),
    );
    let diags = s.diagnostics_for(&uri);
    assert_eq!(diags.len(), 1, "{diags:?}");
    assert!(
        diags[0]["message"]
            .as_str()
            .unwrap()
            .starts_with("syntax error")
    );
    assert_eq!(range(&diags[0]).0, 1, "{diags:?}");
    // The used file is no longer used: its diagnostics are withdrawn.
    assert_eq!(s.diagnostics_for(&lib_uri), Vec::<Value>::new());
    s.notify(
        "textDocument/didChange",
        json!({"textDocument": {"uri": uri, "version": 3},
               "contentChanges": [{"text": "design x = 1 in [0, 2]\nminimize (x - 1)^2\n"}]}),
    );
    assert_eq!(s.diagnostics_for(&uri), Vec::<Value>::new());

    // Formatting: the whole text replaced by `eelc fmt`'s layout.
    s.notify(
        "textDocument/didChange",
        json!({"textDocument": {"uri": uri, "version": 4},
               "contentChanges": [{"text": "param  a=1\nreport a*2"}]}),
    );
    let edits = s.request(
        "textDocument/formatting",
        json!({"textDocument": {"uri": uri}, "options": {"tabSize": 4, "insertSpaces": true}}),
    );
    assert_eq!(
        edits[0]["newText"],
        json!("param a = 1\nreport a * 2\n"),
        "{edits}"
    );
    assert_eq!(range(&edits[0]), (0, 0, 1, 10));

    let r = s.request("shutdown", Value::Null);
    assert!(r.is_null());
    s.notify("exit", Value::Null);
    s.stdin = None;
    let deadline = Instant::now() + TIMEOUT;
    let status = loop {
        if let Some(st) = s.child.try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < deadline, "the server did not exit");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    let _ = std::fs::remove_dir_all(&dir);
}
