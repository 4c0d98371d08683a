//! `sure import IN.safetensors OUT.sure`: convert an export of `tools/` to a `.sure` blob.

use std::path::PathBuf;

use anyhow::{Context, Result};

/// Arguments of `sure import`.
#[derive(clap::Args)]
pub struct Args {
    /// The safetensors file written by tools/export.py.
    pub input: PathBuf,
    /// The .sure blob to write.
    pub output: PathBuf,
}

/// Runs `sure import`.
pub fn run(args: Args) -> Result<()> {
    match std::fs::metadata(&args.input) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            anyhow::bail!("'{}' does not exist", args.input.display())
        }
        Err(e) => anyhow::bail!("cannot read '{}': {e}", args.input.display()),
        Ok(m) if m.is_dir() => anyhow::bail!(
            "'{}' is a directory, not a safetensors file",
            args.input.display()
        ),
        Ok(m) if !m.is_file() => {
            anyhow::bail!("'{}' is not a regular file", args.input.display())
        }
        Ok(_) => {}
    }
    super::check_output_path(&args.output)?;
    let bytes = std::fs::read(&args.input)
        .with_context(|| format!("cannot read '{}'", args.input.display()))?;
    let blob = sure_host::engine::import_safetensors(&bytes)
        .with_context(|| format!("cannot import '{}'", args.input.display()))?;
    std::fs::write(&args.output, &blob)
        .with_context(|| format!("cannot write '{}'", args.output.display()))?;
    outln!(
        "wrote {} ({} bytes) from {}",
        args.output.display(),
        blob.len(),
        args.input.display()
    );
    Ok(())
}
