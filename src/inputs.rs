//! What counts as a command's input, so that no output overwrites one: the files and
//! folders given, and every file a capture folder's manifest ([`crate::capture::input_files`])
//! or a fit folder's description ([`crate::fit::file::input_files`]) names, links resolved.
//! Above `capture` and `fit`, which own those formats, and above `output`, which writes
//! safely but knows no folder formats.

use std::path::Path;

use crate::output::{resolve, OutputError};

/// Refuses an output that is one of `inputs` (files or folders), lies inside an input
/// folder, or is (after links are resolved) a file that an input capture folder's
/// manifest or an input fit folder's description names ([`crate::capture::input_files`],
/// [`crate::fit::file::input_files`]).
pub fn check_not_input(output: &Path, inputs: &[&Path]) -> Result<(), OutputError> {
    let out = resolve(output);
    for input in inputs {
        let inp = resolve(input);
        if out == inp {
            return Err(OutputError::IsInput {
                path: output.display().to_string(),
                input: input.display().to_string(),
            });
        }
        // A capture or fit folder's files, resolved: an image linked from elsewhere is
        // an input too.
        let named = crate::capture::input_files(input)
            .into_iter()
            .chain(crate::fit::file::input_files(input));
        for file in named {
            if resolve(&file) == out {
                return Err(OutputError::IsInput {
                    path: output.display().to_string(),
                    input: format!("{} (named by {})", file.display(), input.display()),
                });
            }
        }
        if inp.is_dir() && out.starts_with(&inp) {
            return Err(OutputError::InsideInput {
                path: output.display().to_string(),
                input: input.display().to_string(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_inside_an_input_folder_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let inner = d.path().join("manifest.json");
        assert!(check_not_input(&inner, &[d.path()]).is_err());
        let other = tempfile::tempdir().unwrap();
        assert!(check_not_input(&other.path().join("x.btf"), &[d.path()]).is_ok());
    }
}
