//! The docs against the tree: every statement of README.md, ARCHITECTURE.md, docs/*.md and the
//! other committed notes that the tree itself can check.
//!
//! - a repository path (`sure-core/src/arena.rs`, `scripts/size-report.sh`) names a tracked file
//!   or folder, and a bare file name (`i8_wino.rs`) a tracked file somewhere;
//! - a `sure` command names a subcommand the binary has, with flags its `--help` lists;
//! - a script's or a tool's flag (`scripts/cross-build.sh --stm32h7`) and an environment
//!   variable set before it (`SURE_FRAME=160x120`) are read by the tree;
//! - a Rust path (`RefineParams::ON_TARGET`) and a function's name (`refine_matches`) are
//!   defined in the tree;
//! - the counted statements: ARCHITECTURE.md's number of files that allow `unsafe`, and the
//!   arena sizes that docs/FIRMWARE.md gives, against `quant_arena_bytes`.
//!
//! The figures measured under QEMU (instructions, flash) are held by the QEMU tests and the size
//! report against `budgets/`, not here. Rerun: `cargo test -p sure-host --test docs`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The tracked files (`git ls-files`), as repository-relative paths; outside a git checkout (a
/// source archive), every file but the ones a build or a run makes.
fn tracked() -> BTreeSet<String> {
    let git = Command::new("git")
        .args(["ls-files", "-z"])
        .current_dir(root())
        .output();
    if let Some(out) = git.ok().filter(|o| o.status.success()) {
        return String::from_utf8_lossy(&out.stdout)
            .split('\0')
            .filter(|p| !p.is_empty())
            .map(str::to_string)
            .collect();
    }
    fn walk(dir: &Path, rel: &str, out: &mut BTreeSet<String>) {
        for e in std::fs::read_dir(dir).expect("read the tree").flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let path = if rel.is_empty() {
                name.clone()
            } else {
                format!("{rel}/{name}")
            };
            let made = name == ".git" || name == "target" || name == ".venv" || path == "data";
            if made {
                continue;
            }
            if e.path().is_dir() {
                walk(&e.path(), &path, out);
            } else {
                out.insert(path);
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(&root(), "", &mut out);
    out
}

/// The prose that the tests hold: the top-level notes, docs/ and the notes beside the data.
fn docs(files: &BTreeSet<String>) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = files
        .iter()
        .filter(|p| p.ends_with(".md"))
        .map(|p| {
            let text = std::fs::read_to_string(root().join(p)).expect("read doc");
            (p.clone(), text)
        })
        .collect();
    out.sort();
    assert!(
        out.iter().any(|(p, _)| p == "README.md")
            && out.iter().any(|(p, _)| p == "ARCHITECTURE.md"),
        "README.md and ARCHITECTURE.md are tracked"
    );
    out
}

/// The code of a Markdown text, each piece with its line: the inline spans (`` `…` ``) of the
/// prose, and every line of a fenced block.
fn code(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            out.push((i + 1, line.to_string()));
            continue;
        }
        let mut parts = line.split('`');
        parts.next();
        while let Some(span) = parts.next() {
            if parts.clone().next().is_none() {
                break; // an unclosed tick
            }
            out.push((i + 1, span.to_string()));
            parts.next();
        }
    }
    out
}

/// `{a,b}` expanded (one level, as the docs write it).
fn braces(token: &str) -> Vec<String> {
    let (Some(l), Some(r)) = (token.find('{'), token.find('}')) else {
        return vec![token.to_string()];
    };
    if r < l {
        return vec![token.to_string()];
    }
    token[l + 1..r]
        .split(',')
        .map(|alt| format!("{}{alt}{}", &token[..l], &token[r + 1..]))
        .collect()
}

/// `pattern` with `*` against `name`, as a shell glob within one path (no `/` rule needed here).
fn glob(pattern: &str, name: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == name;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !name.starts_with(first) || !name[first.len()..].ends_with(last) {
        return false;
    }
    let mut rest = &name[first.len()..name.len() - last.len()];
    for mid in &parts[1..parts.len() - 1] {
        match rest.find(mid) {
            Some(k) => rest = &rest[k + mid.len()..],
            None => return false,
        }
    }
    true
}

/// The tokens of a code piece, stripped of the punctuation that prose and shells put around a
/// path (quotes, brackets, a trailing comma or colon, a `:LINE` suffix).
fn tokens(piece: &str) -> impl Iterator<Item = &str> {
    piece.split_whitespace().map(|t| {
        let t = t.trim_matches(|c: char| "\"'()[],;".contains(c));
        let t = t.trim_end_matches(['.', ':']);
        match t.split_once(':') {
            Some((p, n)) if n.chars().all(|c| c.is_ascii_digit() || c == '-') => p,
            _ => t,
        }
    })
}

/// Paths under these are made by a run (builds, data, the venv, a run's outputs), not tracked.
const MADE: &[&str] = &[
    "target/",
    "data/",
    "tools/.venv",
    "firmware-example/target",
    "fuzz/target",
    "fuzz/corpus",
    "fuzz/artifacts",
];

#[test]
fn every_path_the_docs_name_is_tracked() {
    let files = tracked();
    let dirs: BTreeSet<String> = files
        .iter()
        .flat_map(|f| {
            f.match_indices('/')
                .map(|(k, _)| f[..k].to_string())
                .collect::<Vec<_>>()
        })
        .collect();
    let tops: BTreeSet<&str> = files.iter().filter_map(|f| f.split('/').next()).collect();
    let names: BTreeSet<&str> = files.iter().filter_map(|f| f.rsplit('/').next()).collect();
    let mut missing = Vec::new();
    let mut checked = 0;
    for (doc, text) in docs(&files) {
        let base = Path::new(&doc).parent().unwrap_or(Path::new(""));
        for (line, piece) in code(&text) {
            for token in tokens(&piece) {
                let token = token.trim_start_matches("./");
                let pathy = token.contains('/')
                    && !token.contains("//")
                    && !token.contains('<')
                    && !token.contains('=')
                    && !token.contains("...")
                    && !token.starts_with('/')
                    && !token.starts_with('-')
                    && token
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || "_./{},*+-".contains(c));
                let bare = !token.contains('/')
                    && [".rs", ".md", ".sh", ".py", ".toml"]
                        .iter()
                        .any(|e| token.ends_with(e) && token.len() > e.len())
                    && token
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c));
                if bare {
                    checked += 1;
                    if !names.contains(token) && !MADE.iter().any(|m| token.starts_with(m)) {
                        missing.push(format!("{doc}:{line}: no tracked file is named `{token}`"));
                    }
                    continue;
                }
                if !pathy || MADE.iter().any(|m| token.starts_with(m)) {
                    continue;
                }
                for path in braces(token) {
                    let path = path.trim_end_matches('/');
                    // Relative to the repository root, or to the doc's own folder.
                    let found = [PathBuf::from(path), base.join(path)].iter().any(|p| {
                        let p = p.to_string_lossy().replace('\\', "/");
                        if p.contains('*') {
                            files.iter().any(|f| glob(&p, f)) || dirs.iter().any(|d| glob(&p, d))
                        } else {
                            files.contains(&p) || dirs.contains(&p)
                        }
                    });
                    let first = path.split('/').next().unwrap_or("");
                    // `src/…` within a crate's section: some crate's file.
                    if first == "src" {
                        checked += 1;
                        let tail = format!("*/{path}");
                        if !files.iter().any(|f| glob(&tail, f)) {
                            missing.push(format!("{doc}:{line}: no crate has `{path}`"));
                        }
                        continue;
                    }
                    // A path whose first part is not a tracked top-level entry is not ours (a
                    // target triple, a crate path such as `image/png`, a folder on the robot).
                    let ours = tops.contains(first)
                        || dirs.contains(&base.join(first).to_string_lossy().to_string());
                    if ours {
                        checked += 1;
                        if !found {
                            missing.push(format!("{doc}:{line}: `{path}` is not tracked"));
                        }
                    }
                }
            }
        }
    }
    assert!(
        checked > 200,
        "only {checked} paths found: the parser lost them"
    );
    assert!(missing.is_empty(), "{}", missing.join("\n"));
}

/// The `sure` commands of the docs: each command's words after `sure` up to the first flag,
/// and its flags, cut at a shell separator.
fn sure_commands(piece: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let words: Vec<&str> = piece.split_whitespace().collect();
    for (k, w) in words.iter().enumerate() {
        let w = w.trim_matches(|c: char| "\"'(".contains(c));
        if w != "sure" && !w.ends_with("/release/sure") && !w.ends_with("/debug/sure") {
            continue;
        }
        // `cargo run --release --bin sure -- match …`: the words after `--`.
        let mut rest = &words[k + 1..];
        if words.get(k.wrapping_sub(1)) == Some(&"--bin") {
            match rest.iter().position(|&r| r == "--") {
                Some(d) => rest = &rest[d + 1..],
                None => continue,
            }
        }
        let cmd: Vec<String> = rest
            .iter()
            .take_while(|r| !["|", "&&", ";", ">", "2>&1", "||"].contains(r))
            .map(|r| r.trim_matches(|c: char| "\"'),".contains(c)).to_string())
            .collect();
        // Prose such as "the `sure` command": no subcommand follows.
        if cmd
            .first()
            .is_some_and(|c| c.chars().all(|c| c.is_ascii_lowercase()))
        {
            out.push(cmd);
        }
    }
    out
}

#[test]
fn every_sure_command_of_the_docs_exists_with_its_flags() {
    let files = tracked();
    let help = |path: &[&str]| -> Option<String> {
        let out = Command::new(env!("CARGO_BIN_EXE_sure"))
            .args(path)
            .arg("--help")
            .output()
            .expect("run sure");
        out.status
            .success()
            .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
    };
    let top = help(&[]).expect("sure --help");
    let mut bad = Vec::new();
    let mut checked = 0;
    for (doc, text) in docs(&files) {
        for (line, piece) in code(&text) {
            for cmd in sure_commands(&piece) {
                let sub = cmd[0].as_str();
                if !top.contains(&format!("  {sub} ")) && !top.contains(&format!("  {sub}\n")) {
                    bad.push(format!("{doc}:{line}: `sure {sub}` is no subcommand"));
                    continue;
                }
                let mut path = vec![sub];
                let sub_help = help(&path).expect("sub help");
                // `sure eval hpatches`, `sure debug …`: a second word that the first lists.
                if let Some(second) = cmd.get(1) {
                    if !second.starts_with('-') && sub_help.contains(&format!("  {second} ")) {
                        path.push(second);
                    }
                }
                let Some(h) = help(&path) else {
                    bad.push(format!(
                        "{doc}:{line}: `sure {}` has no help",
                        path.join(" ")
                    ));
                    continue;
                };
                checked += 1;
                for flag in cmd.iter().filter(|f| f.starts_with("--")) {
                    let flag = flag.split('=').next().unwrap_or(flag);
                    if !h.contains(&format!("{flag} ")) && !h.contains(&format!("{flag}\n")) {
                        bad.push(format!(
                            "{doc}:{line}: `sure {}` has no flag `{flag}`",
                            path.join(" ")
                        ));
                    }
                }
            }
        }
    }
    assert!(
        checked > 30,
        "only {checked} commands found: the parser lost them"
    );
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The tracked text that a script's environment variable can be read in.
fn sources(files: &BTreeSet<String>) -> String {
    let mut all = String::new();
    for f in files {
        let code = [".rs", ".sh", ".py", ".x", ".toml"]
            .iter()
            .any(|e| f.ends_with(e))
            || f.starts_with(".ci/")
            || f.ends_with("-run.sh");
        if code {
            all += &std::fs::read_to_string(root().join(f)).unwrap_or_default();
            all.push('\n');
        }
    }
    all
}

#[test]
fn every_script_flag_and_variable_of_the_docs_is_read() {
    let files = tracked();
    let all = sources(&files);
    let mut bad = Vec::new();
    let mut checked = 0;
    for (doc, text) in docs(&files) {
        for (line, piece) in code(&text) {
            let words: Vec<&str> = piece.split_whitespace().collect();
            for (k, w) in words.iter().enumerate() {
                let w = w.trim_start_matches("./");
                let script = (w.starts_with("scripts/") || w.starts_with("tools/"))
                    && (w.ends_with(".sh") || w.ends_with(".py"))
                    || w == ".ci/run"
                    || w == "qemu-run.sh";
                if !script
                    || !files
                        .iter()
                        .any(|f| f == w || f.ends_with(&format!("/{w}")))
                {
                    continue;
                }
                let file = files
                    .iter()
                    .find(|f| *f == w || f.ends_with(&format!("/{w}")))
                    .unwrap();
                let body = std::fs::read_to_string(root().join(file)).expect("read script");
                for flag in words[k + 1..]
                    .iter()
                    .take_while(|r| !["|", "&&", ";", ">", "||"].contains(r))
                    .filter(|f| f.starts_with("--") && f.len() > 2)
                {
                    let flag = flag
                        .split('=')
                        .next()
                        .unwrap_or(flag)
                        .trim_end_matches(|c: char| ",)`".contains(c));
                    checked += 1;
                    if !body.contains(flag) {
                        bad.push(format!("{doc}:{line}: `{w}` reads no `{flag}`"));
                    }
                }
                // `NAME=value … script`: NAME is read by the script or by what it builds.
                for var in words[..k].iter().rev().take_while(|v| v.contains('=')) {
                    let name = var.split('=').next().unwrap_or("");
                    let ours = !name.is_empty()
                        && name.chars().all(|c| c.is_ascii_uppercase() || c == '_')
                        && !name.starts_with("CARGO_")
                        && !["RUSTFLAGS", "PATH", "RUST_LOG", "RUST_BACKTRACE"].contains(&name);
                    if ours {
                        checked += 1;
                        if !all.contains(name) {
                            bad.push(format!("{doc}:{line}: nothing reads `{name}`"));
                        }
                    }
                }
            }
        }
    }
    assert!(
        checked > 10,
        "only {checked} flags found: the parser lost them"
    );
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// Crates and modules outside the tree whose paths the docs name.
const FOREIGN: &[&str] = &[
    "core",
    "std",
    "alloc",
    "nalgebra",
    "half",
    "bytemuck",
    "crc",
    "libm",
    "heapless",
    "fixed",
    "micromath",
    "cortex_m",
    "cortex_m_rt",
    "cortex_m_semihosting",
    "defmt",
    "defmt_rtt",
    "embassy_stm32",
    "embassy_executor",
    "embassy_time",
    "image",
    "imageproc",
    "clap",
    "serde",
    "safetensors",
    "criterion",
    "rayon",
    "anyhow",
    "torch",
    "np",
    "cv2",
    "F",
    "nn",
    "kornia",
    "panic_probe",
    "stm32_metapac",
    "indicatif",
    "tempfile",
    "thiserror",
    "PllMul",
    "VoltageScale",
    "select_nth_unstable",
];

/// Names the docs' history gives to code that is gone (the flash table, the speed steps): each
/// must still be in the docs and in no source.
const GONE: &[&str] = &[
    "dot4_rows72",
    "dot4_i8_patch",
    "head_scores",
    "from_core",
    "to_core",
    "math_sse2",
    "exp4_sub",
];

#[test]
fn every_rust_name_of_the_docs_is_defined() {
    let files = tracked();
    let mut words = BTreeSet::new();
    // The sources but this test, whose lists name what is gone.
    for f in files.iter().filter(|f| *f != "sure-host/tests/docs.rs") {
        if [".rs", ".py", ".sh", ".toml", ".x"]
            .iter()
            .any(|e| f.ends_with(e))
        {
            let text = std::fs::read_to_string(root().join(f)).unwrap_or_default();
            for w in text.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')) {
                if !w.is_empty() {
                    words.insert(w.to_string());
                }
            }
        }
    }
    let ident = |s: &str| {
        s.chars()
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
    };
    let mut bad = Vec::new();
    let mut checked = 0;
    let mut gone_seen = BTreeSet::new();
    for (doc, text) in docs(&files) {
        let mut fenced = false;
        for (i, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("```") {
                fenced = !fenced;
            }
            if fenced {
                continue;
            }
            for piece in code(line).into_iter().map(|(_, p)| p) {
                // `Name::item(…)`, `Type<W>`, `name()`: the name without its arguments.
                let mut name = piece.trim().trim_end_matches("()").to_string();
                if let Some(k) = name.find(['(', '<']) {
                    name.truncate(k);
                }
                let segs: Vec<&str> = name.split("::").collect();
                if segs.iter().any(|s| !ident(s)) || FOREIGN.contains(&segs[0]) {
                    continue;
                }
                let rusty = segs.len() > 1
                    // snake_case with an underscore: a function, a field, a constant's module
                    || (name.contains('_')
                        && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
                        && !name.starts_with('_'))
                    // CamelCase: a type
                    || (name.chars().next().is_some_and(|c| c.is_ascii_uppercase())
                        && name.chars().skip(1).any(|c| c.is_ascii_uppercase())
                        && name.chars().any(|c| c.is_ascii_lowercase())
                        && !name.contains('_'));
                if !rusty {
                    continue;
                }
                checked += 1;
                for s in segs {
                    if GONE.contains(&s) {
                        gone_seen.insert(s.to_string());
                    } else if !words.contains(s) {
                        bad.push(format!(
                            "{doc}:{}: `{s}` (of `{piece}`) is in no source",
                            i + 1
                        ));
                    }
                }
            }
        }
    }
    assert!(
        checked > 300,
        "only {checked} names found: the parser lost them"
    );
    for g in GONE {
        assert!(
            gone_seen.contains(*g),
            "`{g}` is in no doc now: drop it from GONE"
        );
        assert!(
            !words.contains(*g),
            "`{g}` is in the sources again: drop it from GONE"
        );
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// `n` with thousands commas, as the docs write figures.
fn commas(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// A doc with its white space folded (a statement may break across lines).
fn folded(path: &str) -> String {
    let text = std::fs::read_to_string(root().join(path)).expect("read doc");
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[test]
fn the_arena_sizes_of_the_docs_are_the_plan() {
    use sure_core::{quantized::quant_arena_bytes, Config};
    let [q320, q160, f320, f160] = [
        (320, 240, true),
        (160, 120, true),
        (320, 240, false),
        (160, 120, false),
    ]
    .map(|(w, h, int8)| commas(quant_arena_bytes(&Config::TINY, w, h, int8)));
    let quant = folded("docs/QUANTIZATION.md");
    let firmware = folded("docs/FIRMWARE.md");
    for (doc, text, statement) in [
        (
            "docs/QUANTIZATION.md",
            &quant,
            format!("int8 {q320} B at 320x240"),
        ),
        (
            "docs/QUANTIZATION.md",
            &quant,
            format!("{q160} B at 160x120"),
        ),
        (
            "docs/QUANTIZATION.md",
            &quant,
            format!("{f320} B at 320x240 and {f160} B at 160x120"),
        ),
        (
            "docs/FIRMWARE.md",
            &firmware,
            format!("| `ARENA` (.bss) | `0x2000_0000` | {q320} |"),
        ),
        (
            "docs/FIRMWARE.md",
            &firmware,
            format!("(arena {q160} + frames 2 x 19,200 + 24)"),
        ),
    ] {
        assert!(
            text.contains(&statement),
            "{doc} does not say \"{statement}\""
        );
    }
}

#[test]
fn the_files_that_allow_unsafe_are_the_ones_architecture_names() {
    let files = tracked();
    let allowing: Vec<&String> = files
        .iter()
        .filter(|f| f.starts_with("sure-core/src/") && f.ends_with(".rs"))
        .filter(|f| {
            std::fs::read_to_string(root().join(f))
                .unwrap_or_default()
                .contains("allow(unsafe_code)")
        })
        .collect();
    let arch = folded("ARCHITECTURE.md");
    let start = arch
        .find("* **Unsafe.**")
        .expect("ARCHITECTURE.md's Unsafe bullet");
    let bullet = &arch[start..start + arch[start..].find("* **Dependencies").expect("next bullet")];
    let words = [
        "no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine",
    ];
    let said = format!(
        "`grep -rln 'allow(unsafe_code)' sure-core/src` lists the {} files",
        words[allowing.len().min(9)]
    );
    assert!(bullet.contains(&said), "the bullet should say: {said}");
    for f in allowing {
        let name = f.rsplit('/').next().unwrap();
        assert!(
            bullet.contains(name),
            "ARCHITECTURE.md's Unsafe bullet does not name {f}"
        );
    }
}
