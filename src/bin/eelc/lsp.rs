//! `eelc lsp`: a language server over standard input and output (the Language Server
//! Protocol, `Content-Length` framed JSON-RPC; `lsp-server` for the protocol, `lsp-types`
//! for the messages).
//!
//! Every open document is compiled as a model on open, change and save
//! (`eel_lang::ide::analyze`, the same compilation and diagnostics as `eelc check`); the
//! diagnostics of files it `use`s are published to those files. Hover, go-to-definition
//! and completion answer from the last compilation of the document (see
//! `eel_lang::ide`); formatting is `eelc fmt`'s. Edits that arrive in a burst are compiled once, after the last.
//!
//! The server never stops on bad input: a request with malformed parameters gets an
//! error response, a payload that is not JSON is skipped, and a failure inside a handler
//! is answered as an internal error. Used files are read from disk (an unsaved edit of a
//! used file is seen once it is saved).

use eel::lang::diag::Severity;
use eel::lang::ide::{Analysis, CompletionKind, LineIndex, analyze};
use lsp_server::{Connection, ErrorCode, Message, Notification, Request, RequestId, Response};
use lsp_types as lt;
use std::collections::{HashMap, HashSet};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// One open document.
struct Doc {
    text: String,
    /// The last compilation, `None` until the first and when the text changed since.
    analysis: Option<Analysis>,
}

/// The server's state.
struct Server {
    sender: crossbeam_channel::Sender<Message>,
    /// The operators (shared with the queries, which borrow a document mutably).
    registry: std::sync::Arc<eel::Registry>,
    docs: HashMap<String, Doc>,
    /// Diagnostics published, by the URI they are shown at, then by the open document
    /// whose compilation found them (a used file may be used by several).
    published: HashMap<String, HashMap<String, Vec<lt::Diagnostic>>>,
    shutdown: bool,
}

/// Runs `eelc lsp` until the client says `exit` (or closes the input).
pub fn lsp() -> ExitCode {
    let (conn, reader, writer) = transport();
    let caps = lt::ServerCapabilities {
        text_document_sync: Some(lt::TextDocumentSyncCapability::Options(
            lt::TextDocumentSyncOptions {
                open_close: Some(true),
                change: Some(lt::TextDocumentSyncKind::FULL),
                save: Some(lt::TextDocumentSyncSaveOptions::Supported(true)),
                ..Default::default()
            },
        )),
        hover_provider: Some(lt::HoverProviderCapability::Simple(true)),
        definition_provider: Some(lt::OneOf::Left(true)),
        document_formatting_provider: Some(lt::OneOf::Left(true)),
        completion_provider: Some(lt::CompletionOptions {
            trigger_characters: Some(vec![".".into(), "(".into(), ",".into()]),
            ..Default::default()
        }),
        ..Default::default()
    };
    let caps = match serde_json::to_value(caps) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("eelc lsp: {e}");
            return ExitCode::FAILURE;
        }
    };
    if let Err(e) = conn.initialize(caps) {
        eprintln!("eelc lsp: initialization failed: {e}");
        return ExitCode::FAILURE;
    }
    let mut server = Server {
        sender: conn.sender.clone(),
        registry: std::sync::Arc::new(eel::stdlib::registry()),
        docs: HashMap::new(),
        published: HashMap::new(),
        shutdown: false,
    };
    let mut clean_exit = false;
    while let Ok(msg) = conn.receiver.recv() {
        if let Message::Notification(n) = &msg
            && n.method == "exit"
        {
            clean_exit = server.shutdown;
            break;
        }
        let id = match &msg {
            Message::Request(r) => Some(r.id.clone()),
            _ => None,
        };
        if catch_unwind(AssertUnwindSafe(|| server.handle(msg))).is_err() {
            eprintln!("eelc lsp: internal error while handling a message");
            if let Some(id) = id {
                server.respond(Response::new_err(
                    id,
                    ErrorCode::InternalError as i32,
                    "internal error".into(),
                ));
            }
        }
        // Compile once a burst of edits is over.
        if conn.receiver.is_empty() {
            let uris: Vec<String> = server.docs.keys().cloned().collect();
            for uri in uris {
                if catch_unwind(AssertUnwindSafe(|| server.ensure(&uri))).is_err() {
                    eprintln!("eelc lsp: internal error while compiling {uri}");
                    if let Some(d) = server.docs.get_mut(&uri) {
                        // Do not retry the same text in a loop.
                        d.analysis = Some(analyze("", "", None, &server.registry));
                    }
                }
            }
        }
    }
    drop(server);
    drop(conn);
    // Everything sent is written before the process ends.
    let _ = writer.join();
    let _ = reader.join();
    if clean_exit {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// The connection over stdio: a reader thread that skips payloads that are not JSON-RPC
/// (rather than stopping, as `Connection::stdio` does) and a writer thread.
fn transport() -> (
    Connection,
    std::thread::JoinHandle<()>,
    std::thread::JoinHandle<()>,
) {
    let (to_server, receiver) = crossbeam_channel::unbounded::<Message>();
    let (sender, to_client) = crossbeam_channel::unbounded::<Message>();
    let reader = std::thread::spawn(move || {
        let stdin = std::io::stdin();
        let mut input = stdin.lock();
        loop {
            match Message::read(&mut input) {
                Ok(Some(m)) => {
                    let exit = matches!(&m, Message::Notification(n) if n.method == "exit");
                    if to_server.send(m).is_err() || exit {
                        break;
                    }
                }
                Ok(None) => break,
                Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                    eprintln!("eelc lsp: skipped a malformed message: {e}");
                }
                Err(e) => {
                    eprintln!("eelc lsp: reading the input failed: {e}");
                    break;
                }
            }
        }
    });
    let writer = std::thread::spawn(move || {
        let stdout = std::io::stdout();
        let mut out = stdout.lock();
        for m in to_client {
            if m.write(&mut out).is_err() {
                break;
            }
        }
    });
    (Connection { sender, receiver }, reader, writer)
}

/// The error of a request whose parameters do not parse.
fn bad_params(id: RequestId, e: impl std::fmt::Display) -> Response {
    Response::new_err(id, ErrorCode::InvalidParams as i32, e.to_string())
}

impl Server {
    fn respond(&self, r: Response) {
        let _ = self.sender.send(Message::Response(r));
    }

    fn notify(&self, method: &str, params: impl serde::Serialize) {
        let _ = self.sender.send(Message::Notification(Notification::new(
            method.into(),
            params,
        )));
    }

    fn handle(&mut self, msg: Message) {
        match msg {
            Message::Request(r) => self.request(r),
            Message::Notification(n) => self.notification(n),
            Message::Response(_) => {}
        }
    }

    fn request(&mut self, r: Request) {
        let id = r.id.clone();
        if self.shutdown {
            self.respond(Response::new_err(
                id,
                ErrorCode::InvalidRequest as i32,
                "the server is shutting down".into(),
            ));
            return;
        }
        match r.method.as_str() {
            "shutdown" => {
                self.shutdown = true;
                self.respond(Response::new_ok(id, ()));
            }
            "textDocument/hover" => match serde_json::from_value::<lt::HoverParams>(r.params) {
                Ok(p) => {
                    let result = self.hover(&p.text_document_position_params);
                    self.respond(Response::new_ok(id, result));
                }
                Err(e) => self.respond(bad_params(id, e)),
            },
            "textDocument/definition" => {
                match serde_json::from_value::<lt::GotoDefinitionParams>(r.params) {
                    Ok(p) => {
                        let result = self.definition(&p.text_document_position_params);
                        self.respond(Response::new_ok(id, result));
                    }
                    Err(e) => self.respond(bad_params(id, e)),
                }
            }
            "textDocument/completion" => {
                match serde_json::from_value::<lt::CompletionParams>(r.params) {
                    Ok(p) => {
                        let result = self.completion(&p.text_document_position);
                        self.respond(Response::new_ok(id, result));
                    }
                    Err(e) => self.respond(bad_params(id, e)),
                }
            }
            "textDocument/formatting" => {
                match serde_json::from_value::<lt::DocumentFormattingParams>(r.params) {
                    Ok(p) => {
                        let result = self.formatting(p.text_document.uri.as_str());
                        self.respond(Response::new_ok(id, result));
                    }
                    Err(e) => self.respond(bad_params(id, e)),
                }
            }
            m => self.respond(Response::new_err(
                id,
                ErrorCode::MethodNotFound as i32,
                format!("`{m}` is not supported"),
            )),
        }
    }

    fn notification(&mut self, n: Notification) {
        match n.method.as_str() {
            "textDocument/didOpen" => {
                if let Ok(p) = serde_json::from_value::<lt::DidOpenTextDocumentParams>(n.params) {
                    self.docs.insert(
                        p.text_document.uri.as_str().to_string(),
                        Doc {
                            text: p.text_document.text,
                            analysis: None,
                        },
                    );
                }
            }
            "textDocument/didChange" => {
                if let Ok(p) = serde_json::from_value::<lt::DidChangeTextDocumentParams>(n.params)
                    && let Some(doc) = self.docs.get_mut(p.text_document.uri.as_str())
                {
                    for c in p.content_changes {
                        match c.range {
                            // Full synchronization is what the server asks for; a range
                            // is applied all the same.
                            Some(r) => {
                                let ix = LineIndex::new(&doc.text);
                                let a = ix.offset(&doc.text, r.start.line, r.start.character);
                                let b = ix.offset(&doc.text, r.end.line, r.end.character);
                                doc.text.replace_range(a.min(b)..b.max(a), &c.text);
                            }
                            None => doc.text = c.text,
                        }
                    }
                    doc.analysis = None;
                }
            }
            "textDocument/didSave" => {
                // A saved file may be used by other open documents: recompile them all.
                for d in self.docs.values_mut() {
                    d.analysis = None;
                }
            }
            "textDocument/didClose" => {
                if let Ok(p) = serde_json::from_value::<lt::DidCloseTextDocumentParams>(n.params) {
                    let uri = p.text_document.uri.as_str().to_string();
                    self.docs.remove(&uri);
                    self.publish(&uri, HashMap::new());
                }
            }
            _ => {}
        }
    }

    /// Compiles `uri` if its text changed since the last compilation, and publishes its
    /// diagnostics.
    fn ensure(&mut self, uri: &str) {
        let Some(doc) = self.docs.get(uri) else {
            return;
        };
        if doc.analysis.is_some() {
            return;
        }
        let path = file_path(uri);
        let name = path
            .as_ref()
            .map_or_else(|| uri.to_string(), |p| p.display().to_string());
        let dir = path
            .as_ref()
            .and_then(|p| p.parent())
            .map(Path::to_path_buf);
        let text = doc.text.strip_prefix('\u{feff}').unwrap_or(&doc.text);
        let a = analyze(&name, text, dir.as_deref(), &self.registry);
        let diags = diagnostics(&a, uri);
        if let Some(doc) = self.docs.get_mut(uri) {
            doc.analysis = Some(a);
        }
        self.publish(uri, diags);
    }

    /// Replaces the diagnostics that compiling `origin` found (by target URI) and
    /// publishes every URI whose set changed.
    fn publish(&mut self, origin: &str, by_uri: HashMap<String, Vec<lt::Diagnostic>>) {
        let mut touched: HashSet<String> = by_uri.keys().cloned().collect();
        for (target, m) in &mut self.published {
            if !by_uri.contains_key(target) && m.remove(origin).is_some() {
                touched.insert(target.clone());
            }
        }
        for (target, d) in by_uri {
            self.published
                .entry(target)
                .or_default()
                .insert(origin.to_string(), d);
        }
        for target in touched {
            let mut all: Vec<lt::Diagnostic> = Vec::new();
            if let Some(m) = self.published.get(&target) {
                // The document's own compilation first, then those of documents using it.
                let mut origins: Vec<&String> = m.keys().collect();
                origins.sort_by_key(|o| (**o != target, (*o).clone()));
                for o in origins {
                    for d in &m[o] {
                        if !all
                            .iter()
                            .any(|x| x.range == d.range && x.message == d.message)
                        {
                            all.push(d.clone());
                        }
                    }
                }
            }
            if all.is_empty() {
                self.published.remove(&target);
            }
            let Ok(uri) = target.parse::<lt::Uri>() else {
                continue;
            };
            self.notify(
                "textDocument/publishDiagnostics",
                lt::PublishDiagnosticsParams {
                    uri,
                    diagnostics: all,
                    version: None,
                },
            );
        }
    }

    /// The analysis of a document (compiled first if it changed) and the byte offset of
    /// a position in it.
    fn at(&mut self, p: &lt::TextDocumentPositionParams) -> Option<(&Analysis, usize, String)> {
        let uri = p.text_document.uri.as_str().to_string();
        self.ensure(&uri);
        let a = self.docs.get(&uri)?.analysis.as_ref()?;
        let text = a.sources.text(0);
        let offset = LineIndex::new(text).offset(text, p.position.line, p.position.character);
        Some((a, offset, uri))
    }

    fn hover(&mut self, p: &lt::TextDocumentPositionParams) -> Option<lt::Hover> {
        let registry = self.registry.clone();
        let (a, offset, _) = self.at(p)?;
        let (text, s, e) = a.hover(0, offset, &registry)?;
        Some(lt::Hover {
            contents: lt::HoverContents::Markup(lt::MarkupContent {
                kind: lt::MarkupKind::Markdown,
                value: text,
            }),
            range: Some(range(a, 0, s, e)),
        })
    }

    fn definition(
        &mut self,
        p: &lt::TextDocumentPositionParams,
    ) -> Option<lt::GotoDefinitionResponse> {
        let registry = self.registry.clone();
        let (a, offset, uri) = self.at(p)?;
        let span = a.definition(0, offset, &registry)?;
        let target = file_uri(a, span.file, &uri)?.parse::<lt::Uri>().ok()?;
        Some(lt::GotoDefinitionResponse::Scalar(lt::Location {
            uri: target,
            range: range(a, span.file, span.start, span.end),
        }))
    }

    /// The document formatted as `eelc fmt` does: one edit replacing the whole text, none
    /// when it is formatted, `None` when it does not parse.
    fn formatting(&self, uri: &str) -> Option<Vec<lt::TextEdit>> {
        let text = &self.docs.get(uri)?.text;
        let formatted = eel::lang::parse::fmt::format(text).ok()?;
        if formatted == *text {
            return Some(Vec::new());
        }
        let ix = LineIndex::new(text);
        let (line, character) = ix.position(text, text.len());
        Some(vec![lt::TextEdit {
            range: lt::Range {
                start: lt::Position {
                    line: 0,
                    character: 0,
                },
                end: lt::Position { line, character },
            },
            new_text: formatted,
        }])
    }

    fn completion(&mut self, p: &lt::TextDocumentPositionParams) -> Option<lt::CompletionResponse> {
        let registry = self.registry.clone();
        let (a, offset, _) = self.at(p)?;
        let items = a
            .completions(0, offset, &registry)
            .into_iter()
            .map(|c| {
                let kind = match c.kind {
                    CompletionKind::Operator => lt::CompletionItemKind::FUNCTION,
                    CompletionKind::Argument => lt::CompletionItemKind::PROPERTY,
                    CompletionKind::Value => lt::CompletionItemKind::VARIABLE,
                    CompletionKind::Component => lt::CompletionItemKind::CLASS,
                    CompletionKind::Module => lt::CompletionItemKind::MODULE,
                    CompletionKind::Field => lt::CompletionItemKind::FIELD,
                    CompletionKind::Keyword => lt::CompletionItemKind::KEYWORD,
                };
                lt::CompletionItem {
                    insert_text: (c.kind == CompletionKind::Argument)
                        .then(|| format!("{} = ", c.label)),
                    label: c.label,
                    kind: Some(kind),
                    detail: Some(c.detail),
                    ..Default::default()
                }
            })
            .collect();
        Some(lt::CompletionResponse::Array(items))
    }
}

/// The LSP range of bytes `start..end` of file `file` of an analysis.
fn range(a: &Analysis, file: usize, start: usize, end: usize) -> lt::Range {
    let text = a.sources.text(file);
    let ix = LineIndex::new(text);
    let pos = |o: usize| {
        let (line, character) = ix.position(text, o);
        lt::Position { line, character }
    };
    lt::Range {
        start: pos(start),
        end: pos(end.max(start)),
    }
}

/// The diagnostics of an analysis as LSP diagnostics, by the URI of their file (the
/// document itself is `uri`; it is always present, possibly with none).
fn diagnostics(a: &Analysis, uri: &str) -> HashMap<String, Vec<lt::Diagnostic>> {
    let mut out: HashMap<String, Vec<lt::Diagnostic>> = HashMap::new();
    out.insert(uri.to_string(), Vec::new());
    let mut indexes: HashMap<usize, LineIndex> = HashMap::new();
    let mut range_of = |file: usize, start: usize, end: usize| {
        let text = a.sources.text(file);
        let ix = indexes.entry(file).or_insert_with(|| LineIndex::new(text));
        let (l0, c0) = ix.position(text, start);
        let (l1, c1) = ix.position(text, end.max(start));
        lt::Range {
            start: lt::Position {
                line: l0,
                character: c0,
            },
            end: lt::Position {
                line: l1,
                character: c1,
            },
        }
    };
    for d in &a.diagnostics {
        let Some(target) = file_uri(a, d.span.file, uri) else {
            continue;
        };
        let mut message = d.message.clone();
        for h in &d.hints {
            message.push_str(&format!("\nhelp: {h}"));
        }
        let mut related = Vec::new();
        let labels =
            std::iter::once((d.span, &d.label)).chain(d.secondary.iter().map(|(s, l)| (*s, l)));
        for (span, label) in labels {
            if label.is_empty() {
                continue;
            }
            let Some(u) = file_uri(a, span.file, uri).and_then(|u| u.parse::<lt::Uri>().ok())
            else {
                continue;
            };
            related.push(lt::DiagnosticRelatedInformation {
                location: lt::Location {
                    uri: u,
                    range: range_of(span.file, span.start, span.end),
                },
                message: label.clone(),
            });
        }
        out.entry(target).or_default().push(lt::Diagnostic {
            range: range_of(d.span.file, d.span.start, d.span.end),
            severity: Some(match d.severity {
                Severity::Error => lt::DiagnosticSeverity::ERROR,
                Severity::Warning => lt::DiagnosticSeverity::WARNING,
            }),
            source: Some("eelc".into()),
            message,
            related_information: (!related.is_empty()).then_some(related),
            ..Default::default()
        });
    }
    out
}

/// The URI of file `file` of an analysis: the document's own for file 0, a `file:` URI
/// of the path for a used file.
fn file_uri(a: &Analysis, file: usize, doc_uri: &str) -> Option<String> {
    if file == 0 {
        return Some(doc_uri.to_string());
    }
    if file >= a.sources.len() {
        return None;
    }
    let path = PathBuf::from(a.sources.name(file));
    let path = path.canonicalize().unwrap_or(path);
    path.is_absolute().then(|| path_uri(&path))
}

/// A `file:` URI of an absolute path (bytes other than unreserved characters and `/`
/// percent-encoded).
fn path_uri(path: &Path) -> String {
    let mut s = String::from("file://");
    for b in path.to_string_lossy().bytes() {
        if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
            s.push(b as char);
        } else {
            s.push_str(&format!("%{b:02X}"));
        }
    }
    s
}

/// The path of a `file:` URI (percent-decoded; a `localhost` authority accepted).
fn file_path(uri: &str) -> Option<PathBuf> {
    let rest = uri.strip_prefix("file://")?;
    let rest = rest.strip_prefix("localhost").unwrap_or(rest);
    if !rest.starts_with('/') {
        return None;
    }
    let b = rest.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && let Some(h) = rest.get(i + 1..i + 3)
            && h.bytes().all(|c| c.is_ascii_hexdigit())
            && let Ok(v) = u8::from_str_radix(h, 16)
        {
            out.push(v);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    let s = String::from_utf8(out).ok()?;
    Some(PathBuf::from(s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uris_and_paths_round_trip() {
        let p = Path::new("/tmp/a b/µ%.eel");
        let u = path_uri(p);
        assert_eq!(u, "file:///tmp/a%20b/%C2%B5%25.eel");
        assert_eq!(file_path(&u).as_deref(), Some(p));
        assert_eq!(
            file_path("file://localhost/x.eel"),
            Some(PathBuf::from("/x.eel"))
        );
        assert_eq!(file_path("untitled:Untitled-1"), None);
        assert_eq!(
            file_path("file:///bad%zz%"),
            Some(PathBuf::from("/bad%zz%"))
        );
    }
}
