//! The layout of lumifit, enforced by reading the crate's source text.
//!
//! lumifit is layered as docs/architecture.md describes (issue 14). Bottom to top:
//!
//! | rank | layer      | where                      | holds                                         |
//! |------|------------|----------------------------|-----------------------------------------------|
//! | 0    | `math`     | `src/math/`                | LM solver, linear algebra, simplex            |
//! | 1    | `model`    | `src/model/`               | BRDF, lumitexels, camera, mesh, atlas, ...    |
//! | 2    | `io`       | `src/io/`                  | errors, atomic writes, EXR/PNG/OBJ, scan.json |
//! | 2    | `progress` | `src/progress.rs`          | the `Progress` trait (no terminal)            |
//! | 3    | `backend`  | `src/backend/`             | the traits (`mod.rs`), `cpu/` and `gpu/`      |
//! | 4    | `stages`   | `src/stages/`              | resample, cluster, projection, normal fit, ...|
//! | 5    | `fit`      | `src/fit/`                 | `fit_scan` and its outputs                    |
//! | 6    | `lab`      | `src/lab/`                 | synthesis, evaluation, benchmarks             |
//! | 7    | `cli`      | `src/cli/` (+ `main.rs`)   | clap, printing, one file per command          |
//!
//! A layer may use its own layer and the layers below it, never one above; no file may
//! depend on itself through others. The point is that each layer can be read, tested and
//! changed knowing only what is below it: the solver knows nothing of BRDFs, the stages
//! see the backend only through its traits (so the CPU reference and the GPU kernels are
//! interchangeable), the product never depends on the lab that measures it, and only the
//! command line knows about clap and the terminal.
//!
//! The tests below enforce:
//!
//! 1. `no_import_cycle`: the module graph at file granularity has no cycle; a file's use
//!    of its own ancestors' items (`super::X`) is not counted, since a module and its
//!    submodules are one unit to the rest of the crate.
//! 2. `layers_only_look_down`: no file imports from a layer of higher rank, and every file
//!    is in one of the layers above (`lib.rs`, the crate root, is exempt).
//! 3. `product_does_not_import_lab`: only `lab/` and `cli/` import `lab`.
//! 4. `backend_trait_knows_no_implementation`: `backend/mod.rs` names neither `cpu` nor
//!    `gpu`; `backend/cpu` does not name `backend::gpu`; `stages/` and `fit/` name neither.
//! 5. `only_cli_prints_and_knows_clap`: no `println!`/`eprintln!`/`print!`/`eprint!`/`dbg!`,
//!    no clap and no `indicatif` (the terminal) outside `src/cli/` and `src/main.rs`.
//! 6. `every_kernel_has_three_files`: each `shaders/X.wgsl` has `src/backend/cpu/X.rs` and
//!    `src/backend/gpu/X.rs`; `shaders/` has no subfolder but `shared/`.
//! 7. `readme_links_stay_inside_the_repository`: README.md links only to files of the
//!    repository; docs/*.md too, except that they may link to http(s) pages.
//!
//! and the `selftest_*` tests show, on small trees in memory, that the checks find what
//! they are meant to find (so they cannot pass by reading nothing).
//!
//! # How the source is read
//!
//! No compiler and no dependency: a small hand lexer first blanks (replaces by spaces,
//! keeping newlines and offsets) every comment (`//`, `///`, `//!`, nested `/* */`) and
//! every string or character literal (`"..."`, `b"..."`, `r#"..."#`, `'x'`, `b'x'`, ...;
//! lifetimes are told apart from characters), then splits the rest into identifiers and
//! punctuation. Code under `#[cfg(test)]` is dropped: the attribute and the item after it
//! (a `mod tests { ... }` block found by brace matching, which is safe because braces in
//! literals and comments are already gone; or a `fn`, `use`, field, ... up to its end).
//! A `#[cfg(test)] mod x;` declaration makes the file of `x` test code, dropped too.
//!
//! A file is a node: `lib.rs` is the crate root (shown as `crate`), `foo.rs` and
//! `foo/mod.rs` are `foo`, `foo/bar.rs` is `foo::bar`; `main.rs` and `bin/` are the binary
//! and are no node. Edges come from every path a file names into the crate:
//!
//! - `use` trees, with nested braces, `self` in braces, `as` renames and globs;
//! - paths in code starting with `crate::` (or `$crate::`), `self::` or `super::`;
//! - paths (in `use` or in code) whose first name is a module file declared below the
//!   current module (`use cpu::CpuBackend;` in `backend/mod.rs`);
//!
//! where `self`/`super` are resolved against the file's module (and the inline `mod x { }`
//! blocks around the path). A path names the longest prefix of it that is a module file:
//! `crate::backend::cpu::texel_errors::f` is `backend::cpu::texel_errors` if that file
//! exists, else `backend::cpu`, else `backend`. `pub mod x;` is no edge; an edge from a
//! file to itself is dropped. Paths into other crates (`std::`, `wgpu::`, `::x`) are no
//! edges. Known blind spots, acceptable for this crate: a path that starts with a name
//! brought into scope by another `use` (`use crate::a; a::f()` counts only through the
//! `use`), `#[path]` attributes, and macros that build paths from fragments.
//!
//! # Running against another tree
//!
//! The real-tree tests read `env!("CARGO_MANIFEST_DIR")`, or the directory in the
//! environment variable `LUMIFIT_LAYOUT_ROOT` when it is set (a checkout with `src/`,
//! `shaders/`, `README.md`, `docs/`):
//!
//! ```sh
//! LUMIFIT_LAYOUT_ROOT=/path/to/checkout cargo test --test layout
//! ```

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

// ============================================================================
// Layers
// ============================================================================

/// The layers of docs/architecture.md and their ranks; an edge may not go to a higher rank.
const LAYERS: &[(&str, u32)] = &[
    ("math", 0),
    ("model", 1),
    ("io", 2),
    ("progress", 2),
    ("backend", 3),
    ("stages", 4),
    ("fit", 5),
    ("lab", 6),
    ("cli", 7),
];

fn rank(layer: &str) -> Option<u32> {
    LAYERS.iter().find(|(l, _)| *l == layer).map(|(_, r)| *r)
}

/// The layer of a file (path relative to src/): its top folder, or the stem of a top-level
/// file (`progress.rs` is `progress`); `None` for `lib.rs`, the crate root.
fn layer_of(path: &str) -> Option<&str> {
    if path == "lib.rs" {
        return None;
    }
    Some(match path.split_once('/') {
        Some((top, _)) => top,
        None => path.strip_suffix(".rs").unwrap_or(path),
    })
}

// ============================================================================
// Lexing: blank comments and literals, then tokens
// ============================================================================

fn is_ident_byte(b: u8) -> bool {
    b == b'_' || b.is_ascii_alphanumeric() || b >= 0x80
}

fn utf8_len(b: u8) -> usize {
    match b {
        0xF0..=0xFF => 4,
        0xE0..=0xEF => 3,
        0xC0..=0xDF => 2,
        _ => 1,
    }
}

/// Index just past the closing `quote` of a literal whose body starts at `start`
/// (backslash escapes honoured); the end of the text when it is not closed.
fn end_of_quoted(s: &[u8], start: usize, quote: u8) -> usize {
    let mut j = start;
    while j < s.len() {
        if s[j] == b'\\' {
            j += 2;
            continue;
        }
        if s[j] == quote {
            return j + 1;
        }
        j += 1;
    }
    s.len()
}

/// `text` with every comment and every string, byte-string, raw-string and character
/// literal replaced by spaces (newlines kept), so offsets and line numbers still hold.
fn blank_comments_and_literals(text: &str) -> Vec<u8> {
    let s = text.as_bytes();
    let n = s.len();
    let mut out = s.to_vec();
    let blank = |out: &mut Vec<u8>, from: usize, to: usize| {
        for c in &mut out[from..to.min(n)] {
            if *c != b'\n' {
                *c = b' ';
            }
        }
    };
    let mut i = 0;
    while i < n {
        let b = s[i];
        if b == b'/' && s.get(i + 1) == Some(&b'/') {
            let mut j = i;
            while j < n && s[j] != b'\n' {
                j += 1;
            }
            blank(&mut out, i, j);
            i = j;
        } else if b == b'/' && s.get(i + 1) == Some(&b'*') {
            // Block comments nest in Rust.
            let mut depth = 1;
            let mut j = i + 2;
            while j < n && depth > 0 {
                if s[j] == b'/' && s.get(j + 1) == Some(&b'*') {
                    depth += 1;
                    j += 2;
                } else if s[j] == b'*' && s.get(j + 1) == Some(&b'/') {
                    depth -= 1;
                    j += 2;
                } else {
                    j += 1;
                }
            }
            blank(&mut out, i, j);
            i = j;
        } else if b == b'"' {
            let j = end_of_quoted(s, i + 1, b'"');
            blank(&mut out, i, j);
            i = j;
        } else if b == b'\'' {
            // A character literal, or a lifetime / loop label (left alone).
            if s.get(i + 1) == Some(&b'\\') {
                let mut j = i + 2;
                if j < n {
                    j += utf8_len(s[j]);
                }
                while j < n && s[j] != b'\'' && s[j] != b'\n' {
                    j += 1;
                }
                let j = (j + 1).min(n);
                blank(&mut out, i, j);
                i = j;
            } else if i + 1 < n {
                let len = utf8_len(s[i + 1]);
                if s.get(i + 1 + len) == Some(&b'\'') {
                    blank(&mut out, i, i + 2 + len);
                    i += 2 + len;
                } else {
                    i += 1;
                }
            } else {
                i += 1;
            }
        } else if is_ident_byte(b) {
            let mut j = i;
            while j < n && is_ident_byte(s[j]) {
                j += 1;
            }
            let word = &s[i..j];
            let next = s.get(j).copied();
            if matches!(word, b"r" | b"br" | b"cr") && matches!(next, Some(b'"') | Some(b'#')) {
                let mut k = j;
                while k < n && s[k] == b'#' {
                    k += 1;
                }
                let hashes = k - j;
                if s.get(k) == Some(&b'"') {
                    // Raw string: ends at a quote followed by as many hashes.
                    let mut m = k + 1;
                    let end = loop {
                        if m >= n {
                            break n;
                        }
                        if s[m] == b'"'
                            && s.get(m + 1..m + 1 + hashes)
                                .is_some_and(|h| h.iter().all(|&c| c == b'#'))
                        {
                            break m + 1 + hashes;
                        }
                        m += 1;
                    };
                    blank(&mut out, i, end);
                    i = end;
                    continue;
                }
                // `r#ident`, a raw identifier: the tokenizer deals with it.
            } else if matches!(word, b"b" | b"c") && next == Some(b'"') {
                let end = end_of_quoted(s, j + 1, b'"');
                blank(&mut out, i, end);
                i = end;
                continue;
            } else if word == b"b" && next == Some(b'\'') {
                let end = end_of_quoted(s, j + 1, b'\'');
                blank(&mut out, i, end);
                i = end;
                continue;
            }
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

#[derive(Clone, Debug)]
struct Tok {
    text: String,
    /// An identifier or keyword (not a number, not punctuation).
    ident: bool,
    /// Byte offset in the file.
    off: usize,
}

/// Identifiers (raw identifiers without their `r#`, `$crate` as `crate`), numbers, `::`,
/// and single punctuation characters of blanked code.
fn tokenize(code: &[u8]) -> Vec<Tok> {
    let n = code.len();
    let text = |a: usize, b: usize| String::from_utf8_lossy(&code[a..b]).into_owned();
    let mut toks = Vec::new();
    let mut i = 0;
    while i < n {
        let b = code[i];
        if b.is_ascii_whitespace() {
            i += 1;
        } else if is_ident_byte(b) {
            let mut j = i;
            while j < n && is_ident_byte(code[j]) {
                j += 1;
            }
            if &code[i..j] == b"r"
                && code.get(j) == Some(&b'#')
                && code.get(j + 1).is_some_and(|&c| is_ident_byte(c))
            {
                let mut k = j + 1;
                while k < n && is_ident_byte(code[k]) {
                    k += 1;
                }
                toks.push(Tok {
                    text: text(j + 1, k),
                    ident: true,
                    off: i,
                });
                i = k;
            } else {
                toks.push(Tok {
                    text: text(i, j),
                    ident: !b.is_ascii_digit(),
                    off: i,
                });
                i = j;
            }
        } else if b == b'$'
            && code[i + 1..].starts_with(b"crate")
            && !code.get(i + 6).is_some_and(|&c| is_ident_byte(c))
        {
            toks.push(Tok {
                text: "crate".into(),
                ident: true,
                off: i,
            });
            i += 6;
        } else if b == b':' && code.get(i + 1) == Some(&b':') {
            toks.push(Tok {
                text: "::".into(),
                ident: false,
                off: i,
            });
            i += 2;
        } else {
            let len = utf8_len(b).min(n - i);
            toks.push(Tok {
                text: text(i, i + len),
                ident: false,
                off: i,
            });
            i += len;
        }
    }
    toks
}

// ============================================================================
// Dropping #[cfg(test)] code
// ============================================================================

/// Index just past the `]` of the attribute `#[...]` or `#![...]` starting at `i`.
fn attr_end(t: &[Tok], i: usize) -> Option<usize> {
    let mut k = i + 1;
    if t.get(k).is_some_and(|x| x.text == "!") {
        k += 1;
    }
    if t.get(k).is_none_or(|x| x.text != "[") {
        return None;
    }
    let mut depth = 0i32;
    while k < t.len() {
        match t[k].text.as_str() {
            "[" | "(" | "{" => depth += 1,
            "]" | ")" | "}" => {
                depth -= 1;
                if depth == 0 {
                    return Some(k + 1);
                }
            }
            _ => {}
        }
        k += 1;
    }
    Some(t.len())
}

fn is_cfg_test(t: &[Tok], start: usize, end: usize) -> bool {
    let words: Vec<&str> = t[start..end]
        .iter()
        .map(|x| x.text.as_str())
        .filter(|s| *s != "#" && *s != "!")
        .collect();
    words == ["[", "cfg", "(", "test", ")", "]"]
}

const ITEM_KEYWORDS: &[&str] = &[
    "mod",
    "fn",
    "impl",
    "struct",
    "enum",
    "trait",
    "use",
    "static",
    "const",
    "type",
    "macro_rules",
    "union",
];
const ITEM_MODIFIERS: &[&str] = &[
    "pub", "crate", "in", "self", "super", "(", ")", "unsafe", "async", "extern", "default",
];

/// Index just past the item (or field, statement, match arm) that starts at `start`, after
/// a `#[cfg(test)]`. Records the name of a `mod x;` declaration in `test_mods`.
fn item_end(t: &[Tok], start: usize, test_mods: &mut Vec<String>) -> usize {
    let mut k = start;
    while t.get(k).is_some_and(|x| x.text == "#") {
        match attr_end(t, k) {
            Some(e) => k = e,
            None => break,
        }
    }
    let mut m = k;
    while t
        .get(m)
        .is_some_and(|x| ITEM_MODIFIERS.contains(&x.text.as_str()))
    {
        m += 1;
    }
    let keyword_item = t
        .get(m)
        .is_some_and(|x| ITEM_KEYWORDS.contains(&x.text.as_str()));
    if m + 2 < t.len() && t[m].text == "mod" && t[m + 1].ident && t[m + 2].text == ";" {
        test_mods.push(t[m + 1].text.clone());
        return m + 3;
    }
    let mut depth = 0i32;
    let mut j = k;
    while j < t.len() {
        match t[j].text.as_str() {
            "(" | "[" => depth += 1,
            ")" | "]" | "}" => {
                if depth == 0 {
                    return j; // the end of the enclosing list or block
                }
                depth -= 1;
            }
            "{" if depth == 0 => {
                let mut d = 0i32;
                while j < t.len() {
                    match t[j].text.as_str() {
                        "{" => d += 1,
                        "}" => {
                            d -= 1;
                            if d == 0 {
                                return j + 1;
                            }
                        }
                        _ => {}
                    }
                    j += 1;
                }
                return t.len();
            }
            "{" => depth += 1,
            ";" if depth == 0 => return j + 1,
            // A field, variant, argument or match arm ends at a comma; an item (where
            // clauses, generics) does not.
            "," if depth == 0 && !keyword_item => return j + 1,
            _ => {}
        }
        j += 1;
    }
    t.len()
}

struct Stripped {
    toks: Vec<Tok>,
    /// `#![cfg(test)]`: the whole file is test code.
    whole_file_is_test: bool,
    /// Names `x` of `#[cfg(test)] mod x;` declarations.
    test_mods: Vec<String>,
}

/// The tokens without `#[cfg(test)]` items.
fn strip_test_code(t: Vec<Tok>) -> Stripped {
    let mut keep = vec![true; t.len()];
    let mut test_mods = Vec::new();
    let mut whole_file_is_test = false;
    let mut i = 0;
    while i < t.len() {
        let cfg_test_end = if t[i].text == "#" {
            attr_end(&t, i).filter(|&end| is_cfg_test(&t, i, end))
        } else {
            None
        };
        if let Some(end) = cfg_test_end {
            if t[i + 1].text == "!" {
                whole_file_is_test = true;
                break;
            }
            let item = item_end(&t, end, &mut test_mods);
            keep[i..item].iter_mut().for_each(|k| *k = false);
            i = item;
            continue;
        }
        i += 1;
    }
    let toks = if whole_file_is_test {
        Vec::new()
    } else {
        t.into_iter()
            .zip(keep)
            .filter(|(_, k)| *k)
            .map(|(t, _)| t)
            .collect()
    };
    Stripped {
        toks,
        whole_file_is_test,
        test_mods,
    }
}

// ============================================================================
// Modules, references, the graph
// ============================================================================

/// The module of a file relative to src/: `lib.rs` is `""` (the crate root), `a/mod.rs` and
/// `a.rs` are `a`, `a/b.rs` is `a::b`; `None` for the binary (`main.rs`, `bin/`) and non-Rust files.
fn module_of(path: &str) -> Option<String> {
    if path == "main.rs" || path.starts_with("bin/") {
        return None;
    }
    let stem = path.strip_suffix(".rs")?;
    if stem == "lib" {
        return Some(String::new());
    }
    let stem = stem.strip_suffix("/mod").unwrap_or(stem);
    Some(stem.replace('/', "::"))
}

fn show_module(m: &str) -> &str {
    if m.is_empty() {
        "crate"
    } else {
        m
    }
}

fn join(segs: &[String]) -> String {
    segs.join("::")
}

/// A file of the crate, read.
struct Parsed {
    /// Relative to src/.
    path: String,
    module: String,
    source: String,
    /// Non-test code tokens.
    toks: Vec<Tok>,
}

impl Parsed {
    /// 1-based line number and trimmed source line of a byte offset.
    fn line(&self, off: usize) -> (usize, String) {
        let off = off.min(self.source.len());
        let before = &self.source.as_bytes()[..off];
        let line_no = before.iter().filter(|&&c| c == b'\n').count() + 1;
        let start = before
            .iter()
            .rposition(|&c| c == b'\n')
            .map_or(0, |p| p + 1);
        let end = self.source[start..]
            .find('\n')
            .map_or(self.source.len(), |p| start + p);
        let mut text = self.source[start..end].trim().to_string();
        if text.chars().count() > 140 {
            text = text.chars().take(137).collect::<String>() + "...";
        }
        (line_no, text)
    }

    fn at(&self, off: usize) -> String {
        let (line, text) = self.line(off);
        format!("src/{}:{}: `{}`", self.path, line, text)
    }
}

/// One path a file names into the crate.
struct Ref {
    /// Index into `Analysis::files`.
    file: usize,
    /// Module of the file.
    from: String,
    /// The path, absolute, without the leading `crate`.
    path: Vec<String>,
    /// The module file the path names (the longest prefix of `path` that is one).
    target: String,
    off: usize,
}

impl Ref {
    fn path_text(&self) -> String {
        if self.path.is_empty() {
            "crate".into()
        } else {
            format!("crate::{}", join(&self.path))
        }
    }

    fn names_under(&self, prefix: &[&str]) -> bool {
        let under = |segs: &[String]| {
            segs.len() >= prefix.len() && segs.iter().zip(prefix).all(|(a, b)| a == b)
        };
        under(&self.path)
            || under(
                &self
                    .target
                    .split("::")
                    .map(String::from)
                    .collect::<Vec<_>>(),
            )
    }
}

struct Analysis {
    /// The crate's non-test files, the binary excluded.
    files: Vec<Parsed>,
    /// Module -> index into `files`.
    modules: BTreeMap<String, usize>,
    refs: Vec<Ref>,
}

impl Analysis {
    fn file_of(&self, module: &str) -> &str {
        self.modules
            .get(module)
            .map_or("?", |&i| self.files[i].path.as_str())
    }

    fn describe(&self, r: &Ref) -> String {
        format!("{} names {}", self.files[r.file].at(r.off), r.path_text())
    }
}

/// Parses a `use` tree from `t[*i]`, pushing each leaf path (with the offset of its last
/// token) to `out`: `a::{b, c::{self, d as e}, f::*}` gives `a::b`, `a::c`, `a::c::d`, `a::f`.
fn parse_use_tree(
    t: &[Tok],
    i: &mut usize,
    prefix: Vec<String>,
    out: &mut Vec<(Vec<String>, usize)>,
) {
    let mut path = prefix;
    let mut off = t.get(*i).map_or(0, |x| x.off);
    if t.get(*i).is_some_and(|x| x.text == "::") {
        path.push("::".into()); // a path into another crate
        *i += 1;
    }
    while let Some(tok) = t.get(*i) {
        if tok.ident && tok.text != "as" {
            path.push(tok.text.clone());
            off = tok.off;
            *i += 1;
            if t.get(*i).is_some_and(|x| x.text == "::") {
                *i += 1;
                continue;
            }
            break;
        } else if tok.text == "*" {
            off = tok.off;
            *i += 1;
            break; // a glob names the path before it
        } else if tok.text == "{" {
            *i += 1;
            loop {
                let Some(tok) = t.get(*i) else { return };
                if tok.text == "}" {
                    *i += 1;
                    return;
                }
                let before = *i;
                parse_use_tree(t, i, path.clone(), out);
                match t.get(*i).map(|x| x.text.as_str()) {
                    Some(",") => *i += 1,
                    Some("}") => {}
                    _ if *i == before => *i += 1,
                    _ => {}
                }
            }
        } else {
            break;
        }
    }
    if t.get(*i).is_some_and(|x| x.text == "as") {
        *i += 2;
    }
    if path.last().is_some_and(|s| s == "self") {
        path.pop();
    }
    if !path.is_empty() {
        out.push((path, off));
    }
}

/// The absolute path (without `crate`) of `segs`, written in module `cur`; `None` when it
/// leads into another crate.
fn resolve(
    segs: &[String],
    cur: &[String],
    modules: &BTreeMap<String, usize>,
) -> Option<Vec<String>> {
    let first = segs.first()?.as_str();
    match first {
        "crate" => Some(segs[1..].to_vec()),
        "self" | "super" => {
            let mut base = cur.to_vec();
            let mut k = 0;
            while k < segs.len() {
                match segs[k].as_str() {
                    "self" => {}
                    "super" => {
                        base.pop()?;
                    }
                    _ => break,
                }
                k += 1;
            }
            base.extend_from_slice(&segs[k..]);
            Some(base)
        }
        _ if is_child_module(cur, first, modules) => {
            let mut base = cur.to_vec();
            base.extend_from_slice(segs);
            Some(base)
        }
        _ => None,
    }
}

fn is_child_module(cur: &[String], name: &str, modules: &BTreeMap<String, usize>) -> bool {
    let mut m = cur.to_vec();
    m.push(name.to_string());
    modules.contains_key(&join(&m))
}

/// The longest prefix of `abs` that is a module file (the crate root at worst).
fn owning_module(abs: &[String], modules: &BTreeMap<String, usize>) -> Option<String> {
    (0..=abs.len())
        .rev()
        .map(|k| join(&abs[..k]))
        .find(|m| modules.contains_key(m))
}

/// Every path file `fi` names into the crate.
fn extract_refs(fi: usize, p: &Parsed, modules: &BTreeMap<String, usize>) -> Vec<Ref> {
    let file_mod: Vec<String> = if p.module.is_empty() {
        vec![]
    } else {
        p.module.split("::").map(String::from).collect()
    };
    let t = &p.toks;
    let mut inline: Vec<(String, i32)> = Vec::new(); // open `mod x { }` blocks and their depth
    let mut depth = 0i32;
    let mut out = Vec::new();
    let push = |segs: &[String], off: usize, cur: &[String], out: &mut Vec<Ref>| {
        let Some(abs) = resolve(segs, cur, modules) else {
            return;
        };
        if let Some(target) = owning_module(&abs, modules) {
            out.push(Ref {
                file: fi,
                from: p.module.clone(),
                path: abs,
                target,
                off,
            });
        }
    };
    let mut i = 0;
    while i < t.len() {
        let cur: Vec<String> = file_mod
            .iter()
            .cloned()
            .chain(inline.iter().map(|(n, _)| n.clone()))
            .collect();
        let tx = t[i].text.as_str();
        if t[i].ident && tx == "use" {
            let mut j = i + 1;
            let mut leaves = Vec::new();
            parse_use_tree(t, &mut j, Vec::new(), &mut leaves);
            for (segs, off) in leaves {
                push(&segs, off, &cur, &mut out);
            }
            i = j.max(i + 1);
            continue;
        }
        if t[i].ident && tx == "mod" && i + 2 < t.len() && t[i + 1].ident && t[i + 2].text == "{" {
            inline.push((t[i + 1].text.clone(), depth));
            depth += 1;
            i += 3;
            continue;
        }
        match tx {
            "{" => depth += 1,
            "}" => {
                depth -= 1;
                if inline.last().is_some_and(|(_, d)| *d == depth) {
                    inline.pop();
                }
            }
            _ => {}
        }
        if t[i].ident && i + 2 < t.len() && t[i + 1].text == "::" && t[i + 2].ident {
            let prev = if i > 0 { t[i - 1].text.as_str() } else { "" };
            let prev2 = if i > 1 { t[i - 2].text.as_str() } else { "" };
            let rooted =
                matches!(tx, "crate" | "self" | "super") || is_child_module(&cur, tx, modules);
            // Not the middle of a longer path, a method, or `pub(in crate::x)`.
            if rooted && prev != "::" && prev != "." && !(prev == "in" && prev2 == "(") {
                let mut segs = vec![tx.to_string()];
                let mut off = t[i].off;
                let mut k = i + 1;
                while k + 1 < t.len() && t[k].text == "::" && t[k + 1].ident {
                    segs.push(t[k + 1].text.clone());
                    off = t[k + 1].off;
                    k += 2;
                }
                push(&segs, off, &cur, &mut out);
                i = k;
                continue;
            }
        }
        i += 1;
    }
    out
}

/// Reads a crate given as (path relative to src/, text) pairs.
fn analyse(files: &[(String, String)]) -> Analysis {
    let mut parsed = Vec::new();
    let mut test_modules: BTreeSet<String> = BTreeSet::new();
    for (path, text) in files {
        let Some(module) = module_of(path) else {
            continue;
        };
        let stripped = strip_test_code(tokenize(&blank_comments_and_literals(text)));
        let child = |name: &str| {
            if module.is_empty() {
                name.to_string()
            } else {
                format!("{module}::{name}")
            }
        };
        for name in &stripped.test_mods {
            test_modules.insert(child(name));
        }
        if stripped.whole_file_is_test {
            test_modules.insert(module.clone());
        }
        parsed.push(Parsed {
            path: path.clone(),
            module,
            source: text.clone(),
            toks: stripped.toks,
        });
    }
    let is_test = |m: &str| {
        test_modules
            .iter()
            .any(|t| m == t || m.starts_with(&format!("{t}::")))
    };
    parsed.retain(|p| !is_test(&p.module));
    parsed.sort_by(|a, b| a.path.cmp(&b.path));
    let mut modules = BTreeMap::new();
    for (i, p) in parsed.iter().enumerate() {
        modules.entry(p.module.clone()).or_insert(i);
    }
    let refs = parsed
        .iter()
        .enumerate()
        .flat_map(|(i, p)| extract_refs(i, p, &modules))
        .collect();
    Analysis {
        files: parsed,
        modules,
        refs,
    }
}

// ============================================================================
// The checks: each returns what is wrong, one line (or block) per problem
// ============================================================================

/// Strongly connected components with more than one node (Tarjan).
fn cycles(adj: &BTreeMap<String, BTreeMap<String, Vec<usize>>>) -> Vec<Vec<String>> {
    struct Tarjan<'a> {
        adj: &'a BTreeMap<String, BTreeMap<String, Vec<usize>>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        on_stack: BTreeSet<&'a str>,
        stack: Vec<&'a str>,
        out: Vec<Vec<String>>,
    }
    impl<'a> Tarjan<'a> {
        fn visit(&mut self, v: &'a str) {
            let n = self.index.len();
            self.index.insert(v, n);
            self.low.insert(v, n);
            self.stack.push(v);
            self.on_stack.insert(v);
            let adj = self.adj;
            for w in adj.get(v).into_iter().flat_map(|m| m.keys()) {
                let w = w.as_str();
                if !self.index.contains_key(w) {
                    self.visit(w);
                    let l = self.low[v].min(self.low[w]);
                    self.low.insert(v, l);
                } else if self.on_stack.contains(w) {
                    let l = self.low[v].min(self.index[w]);
                    self.low.insert(v, l);
                }
            }
            if self.low[v] == self.index[v] {
                let mut scc = Vec::new();
                while let Some(w) = self.stack.pop() {
                    self.on_stack.remove(w);
                    scc.push(w.to_string());
                    if w == v {
                        break;
                    }
                }
                if scc.len() > 1 {
                    scc.sort();
                    self.out.push(scc);
                }
            }
        }
    }
    let mut t = Tarjan {
        adj,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        on_stack: BTreeSet::new(),
        stack: Vec::new(),
        out: Vec::new(),
    };
    for v in adj.keys() {
        if !t.index.contains_key(v.as_str()) {
            t.visit(v);
        }
    }
    t.out.sort();
    t.out
}

/// A shortest cycle through `start` inside `scc`: `[start, ..., start]`.
fn cycle_through(
    start: &str,
    scc: &BTreeSet<String>,
    adj: &BTreeMap<String, BTreeMap<String, Vec<usize>>>,
) -> Vec<String> {
    let mut prev: BTreeMap<String, String> = BTreeMap::new();
    let mut queue = VecDeque::from([start.to_string()]);
    while let Some(u) = queue.pop_front() {
        for v in adj
            .get(&u)
            .into_iter()
            .flat_map(|m| m.keys())
            .filter(|v| scc.contains(*v))
        {
            if v == start {
                let mut path = vec![u.clone()];
                while let Some(p) = prev.get(path.last().unwrap()) {
                    path.push(p.clone());
                }
                path.reverse();
                path.push(start.to_string());
                return path;
            }
            if v != start && !prev.contains_key(v) {
                prev.insert(v.clone(), u.clone());
                queue.push_back(v.clone());
            }
        }
    }
    vec![start.to_string()]
}

/// Test 1: every import cycle between files, each with one concrete chain and the lines
/// that make its edges.
/// Whether module `outer` contains module `inner` (`crate` contains every module).
fn is_ancestor(outer: &str, inner: &str) -> bool {
    outer == "crate" || inner.starts_with(&format!("{outer}::"))
}

/// A module and the modules inside it are one unit to the rest of the crate: a submodule
/// may use what its parent defines (`super::X`, Rust's idiom for a parent's shared types,
/// e.g. `backend::gpu::texel_errors` taking the `GpuBackend` of `backend::gpu`), so an
/// edge from a file to one of its ancestors is not counted. Every other edge is, and a
/// cycle through them (siblings, cousins, a parent and its child's sibling) is reported.
fn check_no_import_cycle(a: &Analysis) -> Vec<String> {
    let mut adj: BTreeMap<String, BTreeMap<String, Vec<usize>>> = BTreeMap::new();
    for m in a.modules.keys() {
        adj.entry(m.clone()).or_default();
    }
    for (k, r) in a.refs.iter().enumerate() {
        if r.target != r.from && !is_ancestor(&r.target, &r.from) {
            adj.entry(r.from.clone())
                .or_default()
                .entry(r.target.clone())
                .or_default()
                .push(k);
        }
    }
    let mut problems = Vec::new();
    for scc in cycles(&adj) {
        let set: BTreeSet<String> = scc.iter().cloned().collect();
        let chain = cycle_through(&scc[0], &set, &adj);
        let members: Vec<String> = scc
            .iter()
            .map(|m| format!("{} (src/{})", show_module(m), a.file_of(m)))
            .collect();
        let mut msg = format!(
            "import cycle between {} files: {}\n  cycle: {}",
            scc.len(),
            members.join(", "),
            chain
                .iter()
                .map(|m| show_module(m))
                .collect::<Vec<_>>()
                .join(" -> ")
        );
        for hop in chain.windows(2) {
            let refs = &adj[&hop[0]][&hop[1]];
            let r = &a.refs[refs[0]];
            let more = if refs.len() > 1 {
                format!(" (and {} more)", refs.len() - 1)
            } else {
                String::new()
            };
            msg += &format!(
                "\n    {} -> {}: {}{}",
                show_module(&hop[0]),
                show_module(&hop[1]),
                a.describe(r),
                more
            );
        }
        if scc.len() > 2 {
            // What else ties the component together, to see where to cut it.
            msg += "\n  all edges inside it:";
            for from in &scc {
                for (to, refs) in adj[from].iter().filter(|(to, _)| set.contains(*to)) {
                    let r = &a.refs[refs[0]];
                    let (line, _) = a.files[r.file].line(r.off);
                    msg += &format!(
                        "\n    {} -> {} ({} path(s), first src/{}:{}: {})",
                        show_module(from),
                        show_module(to),
                        refs.len(),
                        a.files[r.file].path,
                        line,
                        r.path_text()
                    );
                }
            }
        }
        problems.push(msg);
    }
    problems
}

/// Test 2: no edge from a layer to a higher-ranked one; every file in a known layer.
fn check_layers_only_look_down(a: &Analysis) -> Vec<String> {
    let mut problems = Vec::new();
    let names: Vec<&str> = LAYERS.iter().map(|(l, _)| *l).collect();
    for p in &a.files {
        if let Some(layer) = layer_of(&p.path).filter(|l| rank(l).is_none()) {
            problems.push(format!(
                "src/{}: `{layer}` is none of the layers ({})",
                p.path,
                names.join(", ")
            ));
        }
    }
    for r in &a.refs {
        let from_file = &a.files[r.file].path;
        let to_file = a.file_of(&r.target);
        let (Some(fl), Some(tl)) = (layer_of(from_file), layer_of(to_file)) else {
            continue;
        };
        let (Some(fr), Some(tr)) = (rank(fl), rank(tl)) else {
            continue;
        };
        if tr > fr {
            problems.push(format!(
                "upward import: {} (layer {fl}, rank {fr}) into src/{to_file} (layer {tl}, rank {tr})",
                a.describe(r)
            ));
        }
    }
    problems
}

/// Test 3: only lab/ and cli/ import lab.
fn check_product_does_not_import_lab(a: &Analysis) -> Vec<String> {
    a.refs
        .iter()
        .filter(|r| r.names_under(&["lab"]))
        .filter(|r| !matches!(layer_of(&a.files[r.file].path), Some("lab") | Some("cli")))
        .map(|r| format!("the product imports the lab: {}", a.describe(r)))
        .collect()
}

/// Test 4: the backend's traits, the CPU backend, the stages and the fit name no
/// implementation they should not know.
fn check_backend_trait_knows_no_implementation(a: &Analysis) -> Vec<String> {
    let mut problems = Vec::new();
    for r in &a.refs {
        let from: Vec<&str> = if r.from.is_empty() {
            vec![]
        } else {
            r.from.split("::").collect()
        };
        let cpu = r.names_under(&["backend", "cpu"]);
        let gpu = r.names_under(&["backend", "gpu"]);
        let why = if from == ["backend"] && (cpu || gpu) {
            "the backend traits (backend/mod.rs) name an implementation"
        } else if from.starts_with(&["backend", "cpu"]) && gpu {
            "the CPU backend names the GPU backend"
        } else if matches!(from.first(), Some(&"stages") | Some(&"fit")) && (cpu || gpu) {
            "stages and fit must see the backend only through its traits"
        } else {
            continue;
        };
        problems.push(format!("{why}: {}", a.describe(r)));
    }
    problems
}

const PRINT_MACROS: &[&str] = &["println", "eprintln", "print", "eprint", "dbg"];
const CLAP_DERIVES: &[&str] = &["Parser", "Args", "Subcommand", "ValueEnum"];
const CLAP_ATTRIBUTES: &[&str] = &["arg", "command", "clap", "value"];

/// Test 5: printing and clap only in cli/ and main.rs (test code aside).
fn check_only_cli_prints_and_knows_clap(a: &Analysis) -> Vec<String> {
    let mut problems = Vec::new();
    for p in a.files.iter().filter(|p| !p.path.starts_with("cli/")) {
        let t = &p.toks;
        let text = |k: usize| t.get(k).map_or("", |x| x.text.as_str());
        for (k, tok) in t.iter().enumerate() {
            if !tok.ident {
                continue;
            }
            let w = tok.text.as_str();
            let what = if PRINT_MACROS.contains(&w)
                && text(k + 1) == "!"
                && matches!(text(k + 2), "(" | "[" | "{")
                && text(k.wrapping_sub(1)) != "."
            {
                format!("`{w}!` outside src/cli/ and src/main.rs")
            } else if w == "clap" || w == "ValueEnum" {
                format!("clap (`{w}`) outside src/cli/")
            } else if w == "indicatif" {
                // Progress bars draw on the terminal: the library reports through
                // `progress::Progress`, and only the command line draws.
                format!("the terminal (`{w}`) outside src/cli/")
            } else if w == "derive"
                && k >= 2
                && text(k - 1) == "["
                && text(k - 2) == "#"
                && text(k + 1) == "("
            {
                let mut j = k + 2;
                let mut found = Vec::new();
                while j < t.len() && t[j].text != ")" {
                    if CLAP_DERIVES.contains(&t[j].text.as_str()) && t[j].text != "ValueEnum" {
                        found.push(t[j].text.clone());
                    }
                    j += 1;
                }
                if found.is_empty() {
                    continue;
                }
                format!("clap derive ({}) outside src/cli/", found.join(", "))
            } else if CLAP_ATTRIBUTES.contains(&w)
                && k >= 2
                && text(k - 1) == "["
                && text(k - 2) == "#"
                && text(k + 1) == "("
            {
                format!("clap attribute `#[{w}(...)]` outside src/cli/")
            } else {
                continue;
            };
            problems.push(format!("{what}: {}", p.at(tok.off)));
        }
    }
    problems
}

/// Test 6: `shaders/X.wgsl` has `src/backend/cpu/X.rs` and `src/backend/gpu/X.rs`; no
/// subfolder of shaders/ but shared/. `shaders` lists paths relative to shaders/, folders
/// with a trailing `/`; `src` lists paths relative to src/.
fn check_every_kernel_has_three_files(shaders: &[String], src: &BTreeSet<String>) -> Vec<String> {
    let mut problems = Vec::new();
    for entry in shaders {
        if let Some(dir) = entry.strip_suffix('/') {
            if !dir.contains('/') && dir != "shared" {
                problems.push(format!(
                    "shaders/{dir}/: shaders/ has no subfolder but shared/"
                ));
            }
        } else if let Some(kernel) = entry.strip_suffix(".wgsl").filter(|k| !k.contains('/')) {
            for side in ["cpu", "gpu"] {
                let rs = format!("backend/{side}/{kernel}.rs");
                if !src.contains(&rs) {
                    problems.push(format!("shaders/{entry}: missing src/{rs}"));
                }
            }
        }
    }
    problems
}

/// The top-level kernels of a shaders/ listing.
fn kernels(shaders: &[String]) -> Vec<&str> {
    shaders
        .iter()
        .filter_map(|e| e.strip_suffix(".wgsl"))
        .filter(|k| !k.contains('/'))
        .collect()
}

/// `line` with its inline code spans blanked.
fn blank_code_spans(line: &str) -> String {
    let b = line.as_bytes();
    let mut out = b.to_vec();
    let mut i = 0;
    while i < b.len() {
        if b[i] != b'`' {
            i += 1;
            continue;
        }
        let run = b[i..].iter().take_while(|&&c| c == b'`').count();
        let mut j = i + run;
        let mut close = None;
        while j < b.len() {
            if b[j] == b'`' {
                let r = b[j..].iter().take_while(|&&c| c == b'`').count();
                if r == run {
                    close = Some(j + r);
                    break;
                }
                j += r;
            } else {
                j += 1;
            }
        }
        match close {
            Some(end) => {
                out[i..end].iter_mut().for_each(|c| *c = b' ');
                i = end;
            }
            None => i += run,
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// (line, target) of every link in a markdown text: `[text](target)`, `![alt](target)`,
/// `[label]: target` and `<http...>` autolinks, outside fenced code and code spans.
fn markdown_links(text: &str) -> Vec<(usize, String)> {
    let mut links = Vec::new();
    let mut fence: Option<&str> = None;
    for (n, raw) in text.lines().enumerate() {
        let trimmed = raw.trim_start();
        let marker = ["```", "~~~"].into_iter().find(|m| trimmed.starts_with(m));
        if let Some(m) = marker {
            match fence {
                None => fence = Some(m),
                Some(open) if open == m => fence = None,
                Some(_) => {}
            }
            continue;
        }
        if fence.is_some() {
            continue;
        }
        let line = blank_code_spans(raw);
        let lt = line.trim_start();
        let definition = lt
            .strip_prefix('[')
            .and_then(|d| d.find("]:").map(|p| &d[p + 2..]));
        if let Some(target) = definition.and_then(|d| d.split_whitespace().next()) {
            links.push((
                n + 1,
                target
                    .trim_start_matches('<')
                    .trim_end_matches('>')
                    .to_string(),
            ));
        }
        let mut rest = line.as_str();
        while let Some(p) = rest.find("](") {
            let after = &rest[p + 2..];
            let target = if let Some(inner) = after.strip_prefix('<') {
                inner.split('>').next().unwrap_or("").to_string()
            } else {
                let mut depth = 0;
                let mut t = String::new();
                for c in after.trim_start().chars() {
                    match c {
                        '(' => depth += 1,
                        ')' if depth == 0 => break,
                        ')' => depth -= 1,
                        c if c.is_whitespace() => break,
                        _ => {}
                    }
                    t.push(c);
                }
                t
            };
            links.push((n + 1, target));
            rest = after;
        }
        let mut rest = line.as_str();
        while let Some(p) = rest.find('<') {
            let after = &rest[p + 1..];
            let autolink = after.starts_with("http://") || after.starts_with("https://");
            if let Some(end) = after.find('>').filter(|_| autolink) {
                links.push((n + 1, after[..end].to_string()));
            }
            rest = after;
        }
    }
    links
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let escaped = b.get(i + 1..i + 3).filter(|_| b[i] == b'%');
        if let Some(v) = escaped
            .and_then(|h| std::str::from_utf8(h).ok())
            .and_then(|h| u8::from_str_radix(h, 16).ok())
        {
            out.push(v);
            i += 3;
            continue;
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Test 7: the links of markdown file `doc` (path relative to the repository) lead to
/// files of the repository; `allow_http` admits http(s) links; `exists` says whether a
/// repository-relative path exists.
fn check_markdown_links(
    doc: &str,
    text: &str,
    allow_http: bool,
    exists: &dyn Fn(&str) -> bool,
) -> Vec<String> {
    let mut problems = Vec::new();
    for (line, target) in markdown_links(text) {
        let at = format!("{doc}:{line}: link `{target}`");
        let path = target.split('#').next().unwrap_or("");
        let scheme = path.find(':').map(|p| &path[..p]).filter(|s| {
            s.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "+.-".contains(c))
        });
        if let Some(scheme) = scheme {
            let http = matches!(scheme.to_ascii_lowercase().as_str(), "http" | "https");
            if !(http && allow_http) {
                problems.push(format!(
                    "{at} is not a relative path inside the repository ({scheme}: link)"
                ));
            }
            continue;
        }
        if path.is_empty() {
            continue; // an anchor in the same file
        }
        if path.starts_with('/') {
            problems.push(format!(
                "{at} is an absolute path, not one relative to {doc}"
            ));
            continue;
        }
        let mut parts: Vec<String> = doc.split('/').map(String::from).collect();
        parts.pop();
        let mut outside = false;
        for part in percent_decode(path).split('/') {
            match part {
                "" | "." => {}
                ".." => {
                    if parts.pop().is_none() {
                        outside = true;
                        break;
                    }
                }
                p => parts.push(p.to_string()),
            }
        }
        if outside {
            problems.push(format!("{at} leaves the repository"));
        } else if !exists(&parts.join("/")) {
            problems.push(format!(
                "{at}: `{}` does not exist in the repository",
                parts.join("/")
            ));
        }
    }
    problems
}

// ============================================================================
// The real tree
// ============================================================================

/// The checkout to check: `$LUMIFIT_LAYOUT_ROOT`, else this crate.
fn repo_root() -> PathBuf {
    std::env::var_os("LUMIFIT_LAYOUT_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
}

/// Files and folders under `dir`, relative to it with `/` separators, folders ending in `/`.
fn walk(dir: &Path) -> Vec<String> {
    fn go(dir: &Path, rel: &str, out: &mut Vec<String>) {
        let Ok(entries) = fs::read_dir(dir) else {
            return;
        };
        let mut entries: Vec<_> = entries.filter_map(Result::ok).collect();
        entries.sort_by_key(|e| e.file_name());
        for e in entries {
            let name = e.file_name().to_string_lossy().into_owned();
            let path = if rel.is_empty() {
                name
            } else {
                format!("{rel}/{name}")
            };
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                out.push(format!("{path}/"));
                go(&e.path(), &path, out);
            } else {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    go(dir, "", &mut out);
    out
}

struct RealTree {
    analysis: Analysis,
    /// Every file under src/ (relative to src/).
    src_files: BTreeSet<String>,
}

fn real() -> &'static RealTree {
    static TREE: OnceLock<RealTree> = OnceLock::new();
    TREE.get_or_init(|| {
        let src = repo_root().join("src");
        let src_files: BTreeSet<String> = walk(&src)
            .into_iter()
            .filter(|p| !p.ends_with('/'))
            .collect();
        let files: Vec<(String, String)> = src_files
            .iter()
            .filter(|p| p.ends_with(".rs"))
            .map(|p| {
                (
                    p.clone(),
                    fs::read_to_string(src.join(p))
                        .unwrap_or_else(|e| panic!("reading src/{p}: {e}")),
                )
            })
            .collect();
        RealTree {
            analysis: analyse(&files),
            src_files,
        }
    })
}

fn assert_clean(what: &str, problems: Vec<String>) {
    assert!(
        problems.is_empty(),
        "{what}: {} problem(s)\n{}\n",
        problems.len(),
        problems.join("\n")
    );
}

#[test]
fn no_import_cycle() {
    assert_clean(
        "import cycles between files of src/",
        check_no_import_cycle(&real().analysis),
    );
}

#[test]
fn layers_only_look_down() {
    assert_clean(
        "imports from a higher layer",
        check_layers_only_look_down(&real().analysis),
    );
}

#[test]
fn product_does_not_import_lab() {
    assert_clean(
        "imports of lab outside lab/ and cli/",
        check_product_does_not_import_lab(&real().analysis),
    );
}

#[test]
fn backend_trait_knows_no_implementation() {
    assert_clean(
        "imports of a backend implementation",
        check_backend_trait_knows_no_implementation(&real().analysis),
    );
}

#[test]
fn only_cli_prints_and_knows_clap() {
    assert_clean(
        "printing or clap outside src/cli/ and src/main.rs",
        check_only_cli_prints_and_knows_clap(&real().analysis),
    );
}

#[test]
fn every_kernel_has_three_files() {
    let shaders = walk(&repo_root().join("shaders"));
    assert!(
        !kernels(&shaders).is_empty(),
        "no shaders/*.wgsl found under {}",
        repo_root().display()
    );
    assert_clean(
        "kernels without their three files",
        check_every_kernel_has_three_files(&shaders, &real().src_files),
    );
}

#[test]
fn readme_links_stay_inside_the_repository() {
    let root = repo_root();
    let exists = |rel: &str| root.join(rel).exists();
    let readme = fs::read_to_string(root.join("README.md")).expect("README.md");
    let mut problems = check_markdown_links("README.md", &readme, false, &exists);
    for doc in walk(&root.join("docs"))
        .iter()
        .filter(|p| p.ends_with(".md") && !p.contains('/'))
    {
        let text = fs::read_to_string(root.join("docs").join(doc))
            .unwrap_or_else(|e| panic!("reading docs/{doc}: {e}"));
        problems.extend(check_markdown_links(
            &format!("docs/{doc}"),
            &text,
            true,
            &exists,
        ));
    }
    assert_clean(
        "markdown links that leave the repository or lead nowhere",
        problems,
    );
}

// ============================================================================
// Self-tests: the checks find what they must, on small trees in memory
// ============================================================================

fn tree(files: &[(&str, &str)]) -> Analysis {
    analyse(
        &files
            .iter()
            .map(|(p, t)| (p.to_string(), t.to_string()))
            .collect::<Vec<_>>(),
    )
}

/// The edges `from -> to` of a tree, self-edges dropped, as strings.
fn edges(a: &Analysis) -> BTreeSet<String> {
    a.refs
        .iter()
        .filter(|r| r.from != r.target)
        .map(|r| format!("{} -> {}", show_module(&r.from), show_module(&r.target)))
        .collect()
}

fn set(items: &[&str]) -> BTreeSet<String> {
    items.iter().map(|s| s.to_string()).collect()
}

#[test]
fn selftest_a_planted_cycle_is_reported_with_its_chain() {
    let a = tree(&[
        ("lib.rs", "pub mod a;\npub mod b;\npub mod c;\n"),
        (
            "a.rs",
            "pub struct X;\npub fn f() -> u32 {\n    crate::b::y()\n}\n",
        ),
        ("b.rs", "use crate::a::X;\npub fn y() -> u32 { 1 }\n"),
        ("c.rs", "use crate::a::X;\n"),
    ]);
    let problems = check_no_import_cycle(&a);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    let p = &problems[0];
    assert!(p.contains("cycle: a -> b -> a"), "{p}");
    assert!(
        p.contains("src/a.rs:3: `crate::b::y()` names crate::b::y"),
        "{p}"
    );
    assert!(
        p.contains("src/b.rs:1: `use crate::a::X;` names crate::a::X"),
        "{p}"
    );
    assert!(!p.contains("c.rs"), "c is not in the cycle: {p}");

    // A longer one: every member listed, one chain through them.
    let a = tree(&[
        ("lib.rs", ""),
        ("p.rs", "use crate::q::Q;"),
        ("q.rs", "use crate::r::R;"),
        ("r.rs", "fn f() { let _ = crate::p::P; }"),
    ]);
    let problems = check_no_import_cycle(&a);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert!(
        problems[0].contains("cycle: p -> q -> r -> p"),
        "{}",
        problems[0]
    );
    assert!(problems[0].contains("between 3 files"), "{}", problems[0]);

    // `pub mod` is no edge, and neither is a self-edge: no cycle here.
    let a = tree(&[
        ("lib.rs", "pub mod a;"),
        ("a/mod.rs", "pub mod b;\nuse crate::a::b::Z;"),
        ("a/b.rs", "use super::super::a::W;"),
    ]);
    assert_eq!(edges(&a), set(&["a -> a::b", "a::b -> a"]));
    // A child using its parent's items is no cycle (see `is_ancestor`) ...
    assert_eq!(check_no_import_cycle(&a).len(), 0);
    // ... but two siblings using each other are, also below a common parent.
    let a = tree(&[
        ("lib.rs", "pub mod a;"),
        ("a/mod.rs", "pub mod b;\npub mod c;"),
        ("a/b.rs", "use super::c::C;"),
        ("a/c.rs", "use crate::a::b::B;"),
    ]);
    assert_eq!(check_no_import_cycle(&a).len(), 1);
    let a = tree(&[
        ("lib.rs", "pub mod a;"),
        (
            "a/mod.rs",
            "pub mod b;\npub struct W;\nfn f() { crate::a::g() }",
        ),
        ("a/b.rs", "use super::W;"),
    ]);
    assert_eq!(edges(&a), set(&["a::b -> a"]));
    assert!(check_no_import_cycle(&a).is_empty());
}

#[test]
fn selftest_b_test_code_is_ignored() {
    let a = tree(&[
        ("lib.rs", ""),
        ("a.rs", "pub fn f() {}\n"),
        (
            "b.rs",
            r##"pub fn y() {}
#[cfg(test)]
mod tests {
    use crate::a::f;
    const BRACE: char = '}';
    const RAW: &str = r#"} } "quoted" }"#;
    const S: &str = "}\"}";
    // }
    /* } /* } */ } */
    fn g<'a>(x: &'a str) -> &'a str { crate::a::f(); x }
    #[test]
    fn t() { crate::a::f() }
}
pub fn after() { crate::c::h() }
#[cfg(test)]
use crate::a::f as also_ignored;
#[cfg(test)]
fn helper() { crate::a::f() }
"##,
        ),
        ("c.rs", "pub fn h() {}\n#[cfg(test)]\nmod tests;\n"),
        (
            "c/tests.rs",
            "use crate::a::f;\nfn t() { println!(\"x\"); }\n",
        ),
        ("d.rs", "#![cfg(test)]\nuse crate::a::f;\n"),
    ]);
    // Only the code after the test module is seen; the test-only files are no nodes.
    assert_eq!(edges(&a), set(&["b -> c"]), "{:?}", edges(&a));
    assert!(!a.modules.contains_key("c::tests") && !a.modules.contains_key("d"));
    assert!(check_only_cli_prints_and_knows_clap(&a).is_empty());

    // Without the attribute, the same module counts.
    let a = tree(&[
        ("lib.rs", ""),
        ("a.rs", ""),
        ("b.rs", "mod tests {\n    use crate::a::f;\n}\n"),
    ]);
    assert_eq!(edges(&a), set(&["b -> a"]));
}

#[test]
fn selftest_c_relative_paths_resolve_against_the_file() {
    let a = tree(&[
        ("lib.rs", "pub mod p;"),
        ("p/mod.rs", "pub mod q;\npub mod z;\nuse self::z::Z;\nuse q::Q;\n"),
        ("p/z.rs", "pub struct Z;"),
        ("p/q/mod.rs", "use super::z::Z;\nmod inner {\n    use super::r::R;\n    fn f() { super::super::z::g() }\n}\n"),
        ("p/q/r.rs", "use super::super::z;\nfn f() { self::helper(); super::Q; }\n"),
        ("p/q/w.rs", "use super::super::super::top::T;\n"),
        ("top.rs", ""),
    ]);
    assert_eq!(
        edges(&a),
        set(&[
            "p -> p::z",
            "p -> p::q",
            "p::q -> p::z",
            "p::q -> p::q::r",
            "p::q::r -> p::z",
            "p::q::r -> p::q",
            "p::q::w -> top"
        ])
    );
    let r: Vec<&Ref> = a
        .refs
        .iter()
        .filter(|r| r.from == "p::q::r" && r.target == "p::z")
        .collect();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].path_text(), "crate::p::z");
}

#[test]
fn selftest_d_nested_braces_self_globs_and_renames() {
    let a = tree(&[
        ("lib.rs", ""),
        ("a/mod.rs", ""),
        ("a/b.rs", ""),
        ("a/c.rs", ""),
        ("e.rs", ""),
        ("g.rs", ""),
        ("h.rs", ""),
        ("k.rs", ""),
        ("f.rs", "use crate::{a::{b, c::D}, e};\nuse crate::g::{self as gee};\npub use crate::h::*;\nuse crate::k as kay;\nuse std::{io, fmt::Write};\n"),
    ]);
    assert_eq!(
        edges(&a),
        set(&[
            "f -> a::b",
            "f -> a::c",
            "f -> e",
            "f -> g",
            "f -> h",
            "f -> k"
        ])
    );
    let paths: BTreeSet<String> = a.refs.iter().map(|r| r.path_text()).collect();
    assert!(
        paths.contains("crate::a::c::D") && paths.contains("crate::g"),
        "{paths:?}"
    );

    // Longest existing prefix: without a/c.rs, crate::a::c::D names a.
    let a = tree(&[
        ("lib.rs", ""),
        ("a/mod.rs", ""),
        ("f.rs", "fn x() { crate::a::c::D::new(); }"),
    ]);
    assert_eq!(edges(&a), set(&["f -> a"]));

    // A child module named in code or in `use` without `crate::`; `std::x::` is no edge
    // even where a child module x exists.
    let a = tree(&[
        (
            "lib.rs",
            "pub mod io;\nuse io::Read;\nfn f() { std::io::stdout(); }\n",
        ),
        ("io.rs", ""),
        (
            "backend/mod.rs",
            "pub mod cpu;\nfn make() -> cpu::CpuBackend { todo!() }\n",
        ),
        ("backend/cpu.rs", ""),
    ]);
    assert_eq!(edges(&a), set(&["crate -> io", "backend -> backend::cpu"]));
}

#[test]
fn selftest_e_an_upward_layer_import_is_reported() {
    let a = tree(&[
        (
            "lib.rs",
            "pub mod model;\npub mod fit;\npub use fit::fit_scan;\n",
        ),
        ("model/mod.rs", "pub mod mesh;"),
        (
            "model/mesh.rs",
            "use crate::fit::fit_scan;\nuse crate::math::lm::Summary;\n",
        ),
        ("math/lm.rs", ""),
        ("fit/mod.rs", "use crate::model::mesh::Mesh;\n"),
        ("io/mod.rs", "use crate::progress::Progress;"),
        ("progress.rs", "use crate::io::ScanError;"),
    ]);
    let problems = check_layers_only_look_down(&a);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    let p = &problems[0];
    assert!(
        p.contains("src/model/mesh.rs:1")
            && p.contains("crate::fit::fit_scan")
            && p.contains("src/fit/mod.rs"),
        "{p}"
    );
    assert!(
        p.contains("layer model, rank 1") && p.contains("layer fit, rank 5"),
        "{p}"
    );

    // A file in no layer is reported.
    let a = tree(&[("lib.rs", ""), ("atlas.rs", ""), ("math/mod.rs", "")]);
    let problems = check_layers_only_look_down(&a);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert!(
        problems[0].starts_with("src/atlas.rs: `atlas` is none of the layers"),
        "{}",
        problems[0]
    );
}

#[test]
fn selftest_f_printing_in_code_counts_not_in_literals_or_comments() {
    let quiet = r####"
// println!("in a line comment");
/// eprintln!("in a doc comment");
/* dbg!(x); /* nested */ print!("in a block comment") */
pub fn f(print: u32) -> String {
    let s = "println!(\"in a string\")";
    let r = r#"eprintln!("in a raw string")"#;
    let c = '!';
    if print != 2 { s.to_string() + r } else { format!("{c}") }
}
"####;
    let a = tree(&[("lib.rs", ""), ("fit/mod.rs", quiet)]);
    assert_eq!(
        check_only_cli_prints_and_knows_clap(&a),
        Vec::<String>::new()
    );

    let loud =
        format!("{quiet}\npub fn g() {{\n    println!(\"out\");\n    std::eprint!(\"err\");\n}}\n");
    let a = tree(&[
        ("lib.rs", ""),
        ("fit/mod.rs", loud.as_str()),
        ("cli/mod.rs", "pub fn h() { println!(\"fine here\"); }"),
        ("main.rs", "fn main() { println!(\"and here\"); }"),
    ]);
    let problems = check_only_cli_prints_and_knows_clap(&a);
    assert_eq!(problems.len(), 2, "{problems:#?}");
    assert!(
        problems[0].contains("`println!`")
            && problems[0].contains("src/fit/mod.rs:13: `println!(\"out\");`"),
        "{}",
        problems[0]
    );
    assert!(
        problems[1].contains("`eprint!`") && problems[1].contains("src/fit/mod.rs:14"),
        "{}",
        problems[1]
    );

    let clap = "use clap::ValueEnum;\n#[derive(Clone, Debug, clap::Args)]\npub struct A {\n    #[arg(long)]\n    x: u32,\n}\n#[derive(Parser)]\nstruct B;\n#[derive(Debug, Clone)]\nstruct Fine;\n";
    let a = tree(&[("lib.rs", ""), ("stages/x.rs", clap)]);
    let problems = check_only_cli_prints_and_knows_clap(&a);
    let lines: Vec<&str> = problems
        .iter()
        .map(|p| {
            p.split(": src/")
                .nth(1)
                .unwrap_or("")
                .split(':')
                .next()
                .unwrap_or("")
        })
        .collect();
    assert_eq!(lines, ["stages/x.rs"; 6], "{problems:#?}");
    assert!(
        problems.iter().any(|p| p.contains("clap derive (Parser)")),
        "{problems:#?}"
    );
    assert!(
        problems.iter().any(|p| p.contains("#[arg(...)]")),
        "{problems:#?}"
    );

    // The terminal is the command line's too: progress bars are drawn only there.
    let a = tree(&[
        ("lib.rs", ""),
        (
            "fit/mod.rs",
            "pub fn f() { let _ = indicatif::ProgressBar::hidden(); }",
        ),
        ("cli/progress.rs", "use indicatif::ProgressBar;"),
    ]);
    let problems = check_only_cli_prints_and_knows_clap(&a);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert!(problems[0].contains("`indicatif`") && problems[0].contains("src/fit/mod.rs:1"));
}

#[test]
fn selftest_g_the_real_tree_is_read() {
    let a = &real().analysis;
    assert!(
        a.modules.len() >= 20,
        "only {} module files read under {}/src: {:?}",
        a.modules.len(),
        repo_root().display(),
        a.modules.keys().collect::<Vec<_>>()
    );
    assert!(
        a.modules.contains_key(""),
        "no src/lib.rs under {}",
        repo_root().display()
    );
    assert!(
        a.refs.len() >= 20,
        "only {} paths into the crate found",
        a.refs.len()
    );
}

#[test]
fn selftest_lab_and_backend_boundaries() {
    let a = tree(&[
        ("lib.rs", ""),
        ("lab/mod.rs", "use crate::fit::fit_scan;"),
        ("cli/bench.rs", "use crate::lab::bench;"),
        ("fit/mod.rs", "use crate::lab::synth::Scene;\nuse crate::backend::Backend;\nfn f() { crate::backend::gpu::GpuBackend::new(); }\n"),
        ("backend/mod.rs", "pub mod cpu;\npub mod gpu;\nuse cpu::CpuBackend;\n"),
        ("backend/cpu/mod.rs", "use crate::backend::gpu::device::GpuContext;\nuse crate::backend::Backend;\n"),
        ("backend/gpu/mod.rs", "use crate::backend::cpu::texel_errors;\n"),
        ("stages/resample.rs", "use crate::backend::{Backend, cpu::CpuBackend};"),
    ]);
    let lab = check_product_does_not_import_lab(&a);
    assert_eq!(lab.len(), 1, "{lab:#?}");
    assert!(
        lab[0].contains("src/fit/mod.rs:1") && lab[0].contains("crate::lab::synth::Scene"),
        "{}",
        lab[0]
    );

    let backend = check_backend_trait_knows_no_implementation(&a);
    assert_eq!(backend.len(), 4, "{backend:#?}");
    assert!(backend
        .iter()
        .any(|p| p.starts_with("the backend traits")
            && p.contains("crate::backend::cpu::CpuBackend")));
    assert!(backend.iter().any(|p| p.starts_with("the CPU backend")
        && p.contains("crate::backend::gpu::device::GpuContext")));
    assert!(backend
        .iter()
        .any(|p| p.contains("src/fit/mod.rs:3") && p.contains("crate::backend::gpu::GpuBackend")));
    assert!(backend
        .iter()
        .any(|p| p.contains("src/stages/resample.rs:1")
            && p.contains("crate::backend::cpu::CpuBackend")));
}

#[test]
fn selftest_kernels_and_markdown_links() {
    let shaders: Vec<String> = [
        "shared/",
        "shared/lafortune.wgsl",
        "relit.wgsl",
        "depth.wgsl",
        "old/",
        "old/x.wgsl",
    ]
    .map(String::from)
    .to_vec();
    let src = set(&[
        "backend/cpu/relit.rs",
        "backend/gpu/relit.rs",
        "backend/cpu/depth.rs",
    ]);
    assert_eq!(kernels(&shaders), ["relit", "depth"]);
    assert_eq!(
        check_every_kernel_has_three_files(&shaders, &src),
        [
            "shaders/depth.wgsl: missing src/backend/gpu/depth.rs",
            "shaders/old/: shaders/ has no subfolder but shared/"
        ]
    );

    let files = set(&[
        "README.md",
        "docs/format.md",
        "docs/architecture.md",
        "src/lib.rs",
        "docs",
    ]);
    let exists = |p: &str| files.contains(p);
    let readme = "See [format](docs/format.md#scan) and ![x](./src/lib.rs), [here](#top).\n\
                  The [spec](../shared/SPEC.md), [web](https://example.com), <https://example.org>,\n\
                  [gone](docs/gone.md \"title\") and `[code](../not/a/link.md)`.\n\
                  ```sh\n[fenced](../also/not.md)\n```\n\
                  [ref]: docs/architecture.md\n";
    let problems = check_markdown_links("README.md", readme, false, &exists);
    assert_eq!(problems.len(), 4, "{problems:#?}");
    assert!(
        problems[0].starts_with("README.md:2: link `../shared/SPEC.md` leaves the repository"),
        "{}",
        problems[0]
    );
    assert!(
        problems[1].contains("`https://example.com` is not a relative path"),
        "{}",
        problems[1]
    );
    assert!(
        problems[2].contains("`https://example.org` is not a relative path"),
        "{}",
        problems[2]
    );
    assert!(
        problems[3].starts_with("README.md:3: link `docs/gone.md`")
            && problems[3].contains("does not exist"),
        "{}",
        problems[3]
    );

    let doc =
        "[back](../README.md), [web](https://example.com), [up](../../x.md), [mail](mailto:a@b)\n";
    let problems = check_markdown_links("docs/architecture.md", doc, true, &exists);
    assert_eq!(problems.len(), 2, "{problems:#?}");
    assert!(
        problems[0].contains("`../../x.md` leaves the repository")
            && problems[1].contains("mailto"),
        "{problems:#?}"
    );
}

#[test]
fn selftest_lexer() {
    let code = "let a = 'x'; let b = b'\\''; let c = '\\u{7d}'; let s = br##\"}\"#}\"##; fn f<'a>(x: &'a u8) { 'outer: loop { break 'outer; } }\nlet r#type = 1; let e = \"é}\"; let d = 'é';";
    let blanked = blank_comments_and_literals(code);
    assert_eq!(blanked.len(), code.len());
    let toks = tokenize(&blanked);
    let braces = toks
        .iter()
        .filter(|t| t.text == "{" || t.text == "}")
        .count();
    assert_eq!(braces, 4, "{toks:?}");
    assert!(toks.iter().any(|t| t.text == "type" && t.ident));
    assert!(
        toks.iter()
            .filter(|t| t.text == "a" || t.text == "outer")
            .count()
            == 5,
        "lifetimes and labels kept"
    );
    let bytes = blanked.clone();
    assert!(String::from_utf8(bytes).is_ok());
}
