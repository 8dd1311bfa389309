//! Every command the documentation shows parses: README.md and `docs/*.md` are read, every line of a
//! fenced shell block (```sh, ```bash, ```console, ```shell or a plain ```) that runs the binary
//! (`slungload ...`, `target/release/slungload ...` or `cargo run --release -- ...`) is collected,
//! and the built binary is run with that command's arguments followed by `--help`. clap parses the
//! arguments in order before it reaches `--help`, so an unknown subcommand, an unknown flag or a bad
//! value of a documented command fails here, while nothing is flown.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Commands that cannot parse without the thing they document, each with the reason. A command is
/// skipped when its text contains the first string. Keep this list as short as it can be.
const SKIP: &[(&str, &str)] = &[(
    // docs/robustness.md, a Slurm array job: `--shard "$SLURM_ARRAY_TASK_ID/8"` is a number only
    // inside the job, where Slurm sets the variable; unexpanded, `--shard` rightly refuses it.
    "$SLURM_ARRAY_TASK_ID",
    "the shard number is set by Slurm inside an array job",
)];

/// At least this many commands must be found, so that the test cannot pass by finding nothing.
const MIN_COMMANDS: usize = 20;

/// One command found in a document.
#[derive(Debug)]
struct DocCommand {
    file: PathBuf,
    line: usize,
    text: String,
    args: Vec<String>,
}

/// The documents: README.md and every `docs/*.md`.
fn documents(root: &Path) -> Vec<PathBuf> {
    let mut files = vec![root.join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/ is readable")
        .map(|e| e.expect("a docs/ entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    files
}

/// Whether a fence's info string names a shell block.
fn is_shell_fence(info: &str) -> bool {
    let lang = info.split_whitespace().next().unwrap_or("");
    matches!(lang, "" | "sh" | "bash" | "console" | "shell")
}

/// The shell lines of `text`'s fenced shell blocks, `\`-continued lines joined, each with the
/// number of its first line. In a ```console block only `$ ` lines are commands (the rest is
/// output).
fn shell_lines(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    // None: outside a block; Some(None): a block that is not a shell's; Some(Some(console)).
    let mut block: Option<Option<bool>> = None;
    let mut pending: Option<(usize, String)> = None;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let trimmed = raw.trim();
        if let Some(info) = trimmed.strip_prefix("```") {
            block = match block {
                None => Some(is_shell_fence(info).then(|| info.trim().starts_with("console"))),
                Some(_) => None,
            };
            if let Some(p) = pending.take() {
                out.push(p);
            }
            continue;
        }
        let Some(Some(console)) = block else { continue };
        let (start, mut joined) = match pending.take() {
            Some((start, so_far)) => (start, so_far + " " + trimmed),
            None => {
                let command = match trimmed.strip_prefix("$ ") {
                    Some(c) => c,
                    None if console => continue,
                    None => trimmed,
                };
                (line_no, command.to_string())
            }
        };
        if joined.ends_with('\\') {
            joined.pop();
            pending = Some((start, joined));
        } else {
            out.push((start, joined));
        }
    }
    if let Some(p) = pending {
        out.push(p);
    }
    out
}

/// Splits a shell line into words: single quotes, double quotes (with `\"`, `\\`, `\$` and `` \` ``
/// escaped inside), backslash escapes outside quotes. A `#` that starts a word begins a comment;
/// an unquoted `|`, `;`, `&`, `<` or `>` ends the command. Variables are not expanded.
fn shell_words(line: &str) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            ' ' | '\t' => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                    in_word = false;
                }
            }
            '#' if !in_word => break,
            '|' | ';' | '&' | '<' | '>' => break,
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(ch) => word.push(ch),
                        None => return Err(format!("unclosed ' in: {line}")),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(ch @ ('"' | '\\' | '$' | '`')) => word.push(ch),
                            Some(ch) => {
                                word.push('\\');
                                word.push(ch);
                            }
                            None => return Err(format!("unclosed \" in: {line}")),
                        },
                        Some(ch) => word.push(ch),
                        None => return Err(format!("unclosed \" in: {line}")),
                    }
                }
            }
            '\\' => {
                in_word = true;
                if let Some(ch) = chars.next() {
                    word.push(ch);
                }
            }
            ch => {
                in_word = true;
                word.push(ch);
            }
        }
    }
    if in_word {
        words.push(word);
    }
    Ok(words)
}

/// A shell variable assignment (`RUST_LOG=debug`), which may come before the command.
fn is_assignment(word: &str) -> bool {
    match word.split_once('=') {
        Some((name, _)) => {
            !name.is_empty()
                && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                && !name.starts_with(|c: char| c.is_ascii_digit())
        }
        None => false,
    }
}

/// The binary's arguments, if `words` run it.
fn binary_args(words: &[String]) -> Option<Vec<String>> {
    let words: Vec<&str> = words
        .iter()
        .map(String::as_str)
        .skip_while(|w| is_assignment(w))
        .collect();
    match words.as_slice() {
        ["slungload" | "target/release/slungload" | "./target/release/slungload", rest @ ..] => {
            Some(rest.iter().map(|s| s.to_string()).collect())
        }
        ["cargo", "run", "--release", "--", rest @ ..] => {
            Some(rest.iter().map(|s| s.to_string()).collect())
        }
        _ => None,
    }
}

fn commands_in(file: &Path) -> Vec<DocCommand> {
    let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    let mut found = Vec::new();
    for (line, shell) in shell_lines(&text) {
        let words = shell_words(&shell)
            .unwrap_or_else(|e| panic!("{}:{line}: cannot split: {e}", file.display()));
        if let Some(args) = binary_args(&words) {
            found.push(DocCommand {
                file: file.to_path_buf(),
                line,
                text: shell.trim().to_string(),
                args,
            });
        }
    }
    found
}

#[test]
fn shell_words_handles_quotes_escapes_and_comments() {
    let w = |s: &str| shell_words(s).unwrap();
    assert_eq!(w("a  b\tc"), ["a", "b", "c"]);
    assert_eq!(w(r#"a "b c" 'd e' f\ g"#), ["a", "b c", "d e", "f g"]);
    assert_eq!(w(r#"--shard "$X/8" 'it''s'"#), ["--shard", "$X/8", "its"]);
    assert_eq!(w(r#""a\"b" '\n'"#), ["a\"b", "\\n"]);
    assert_eq!(w("run --out d   # a comment"), ["run", "--out", "d"]);
    assert_eq!(w("a#b c"), ["a#b", "c"]);
    assert_eq!(w("a | tee log"), ["a"]);
    assert_eq!(w("a > out.txt"), ["a"]);
    assert_eq!(w("a \"\" b"), ["a", "", "b"]);
    assert!(shell_words("a 'b").is_err());
}

#[test]
fn fenced_lines_are_collected_joined_and_output_left_out() {
    let text = "\
text
```sh
slungload sim \\
  --out x
```
```text
slungload not-a-command
```
```console
$ slungload demo --out y
slungload output line
```
```
RUST_LOG=debug cargo run --release -- sweep seeds --seeds 1..3   # c
```
";
    let lines = shell_lines(text);
    let args: Vec<Vec<String>> = lines
        .iter()
        .filter_map(|(_, l)| binary_args(&shell_words(l).unwrap()))
        .collect();
    assert_eq!(
        args,
        [
            vec!["sim", "--out", "x"],
            vec!["demo", "--out", "y"],
            vec!["sweep", "seeds", "--seeds", "1..3"],
        ]
    );
    assert_eq!(lines[0].0, 3);
}

#[test]
fn every_documented_command_parses() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let commands: Vec<DocCommand> = documents(root)
        .iter()
        .flat_map(|f| commands_in(f))
        .collect();
    let mut failures = Vec::new();
    let mut passed = 0;
    let mut skipped = 0;
    for c in &commands {
        if let Some((_, why)) = SKIP.iter().find(|(s, _)| c.text.contains(s)) {
            println!(
                "skipped {}:{}: {} ({why})",
                c.file.strip_prefix(root).unwrap_or(&c.file).display(),
                c.line,
                c.text
            );
            skipped += 1;
            continue;
        }
        let output = Command::new(env!("CARGO_BIN_EXE_slungload"))
            .args(&c.args)
            .arg("--help")
            .current_dir(root)
            .output()
            .expect("the binary runs");
        if output.status.success() {
            passed += 1;
        } else {
            failures.push(format!(
                "{}:{}: `{}` (run as `slungload {} --help`): {}\n{}",
                c.file.strip_prefix(root).unwrap_or(&c.file).display(),
                c.line,
                c.text,
                c.args.join(" "),
                output.status,
                String::from_utf8_lossy(&output.stderr).trim()
            ));
        }
    }
    println!(
        "{} commands found, {passed} parse, {skipped} skipped, {} fail",
        commands.len(),
        failures.len()
    );
    assert!(
        commands.len() >= MIN_COMMANDS,
        "only {} commands found in README.md and docs/*.md (at least {MIN_COMMANDS} expected)",
        commands.len()
    );
    assert!(
        failures.is_empty(),
        "{} documented commands do not parse:\n\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}
