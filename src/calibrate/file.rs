//! The calibration file (`btfgpu calibrate --out CAL.json`, format `btfgpu-calibration`,
//! version 1): written here, and read back by `btfgpu reconstruct --calibration CAL.json`,
//! which takes the rule chosen for its scanner. Layout: `docs/method.md#calibration-file`.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{Calibration, Rule, RULES};

/// The `format` field of a calibration file.
pub const FORMAT: &str = "btfgpu-calibration";
/// The version written and read.
pub const VERSION: u32 = 1;

/// How a calibration was measured (recorded beside the rules it chose).
#[derive(Clone, Copy, Debug)]
pub struct Recorded {
    /// Shot-noise photons per unit of reflectance of the simulated captures.
    pub photons: f64,
    /// Seed of the noise and the scored pairs.
    pub seed: u64,
    /// Pairs scored per reconstruction.
    pub pairs: usize,
    /// Basis rank per channel of the leave-one-out bases.
    pub rank: usize,
}

/// The file's text for `calibrations` measured with `recorded`.
pub fn to_json(calibrations: &[Calibration], recorded: &Recorded) -> String {
    serde_json::to_string_pretty(&serde_json::json!({
        "format": FORMAT,
        "version": VERSION,
        "photons": recorded.photons,
        "seed": recorded.seed,
        "pairs": recorded.pairs,
        "rank": recorded.rank,
        "calibrations": calibrations,
    }))
    .expect("a calibration serializes (plain numbers and strings)")
}

/// One scanner's chosen rule, as a calibration file records it.
#[derive(Clone, Debug, PartialEq)]
pub struct Chosen {
    /// The scanner (the `--device` value the calibration was run with).
    pub scanner: String,
    /// The rule chosen for it.
    pub rule: Rule,
}

/// What is wrong with a calibration file, or with the choice asked of it.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationFileError {
    /// It cannot be read.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Its content is not a calibration file this version reads.
    #[error("{}: {message}", path.display())]
    Content {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The scanner asked for is not in it, or it holds several and none was named.
    #[error("{}: {message}", path.display())]
    Scanner {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

#[derive(Deserialize)]
struct FileIn {
    format: String,
    version: u32,
    calibrations: Vec<CalibrationIn>,
}

#[derive(Deserialize)]
struct CalibrationIn {
    scanner: String,
    scores: Vec<ScoreIn>,
    chosen: usize,
}

#[derive(Deserialize)]
struct ScoreIn {
    rule: RuleIn,
}

#[derive(Deserialize)]
struct RuleIn {
    name: String,
}

/// The rules chosen per scanner in the calibration file `text` (read from `path`, which
/// the errors name).
pub fn parse(path: &Path, text: &str) -> Result<Vec<Chosen>, CalibrationFileError> {
    let bad = |message: String| CalibrationFileError::Content {
        path: path.to_path_buf(),
        message,
    };
    let file: FileIn =
        serde_json::from_str(text).map_err(|e| bad(format!("not a {FORMAT} file ({e})")))?;
    if file.format != FORMAT {
        return Err(bad(format!(
            "format is {:?}, not {FORMAT:?} (written by `btfgpu calibrate --out`)",
            file.format
        )));
    }
    if file.version != VERSION {
        return Err(bad(format!(
            "version {} of the calibration file; this btfgpu reads version {VERSION}",
            file.version
        )));
    }
    if file.calibrations.is_empty() {
        return Err(bad("it holds no calibration".into()));
    }
    let mut out: Vec<Chosen> = Vec::with_capacity(file.calibrations.len());
    for (i, c) in file.calibrations.iter().enumerate() {
        let Some(score) = c.scores.get(c.chosen) else {
            return Err(bad(format!(
                "calibration {i} ({}) chooses rule {} of {}",
                c.scanner,
                c.chosen,
                c.scores.len()
            )));
        };
        let name = &score.rule.name;
        let Some(rule) = RULES.iter().find(|r| r.name == name.as_str()) else {
            return Err(bad(format!(
                "calibration {i} ({}) chooses the rule {name:?}, which this btfgpu does not know (it knows {})",
                c.scanner,
                RULES.iter().map(|r| r.name).collect::<Vec<_>>().join(", ")
            )));
        };
        if out.iter().any(|o| o.scanner == c.scanner) {
            return Err(bad(format!(
                "the scanner {:?} is calibrated twice",
                c.scanner
            )));
        }
        out.push(Chosen {
            scanner: c.scanner.clone(),
            rule: *rule,
        });
    }
    Ok(out)
}

/// Reads the calibration file at `path`.
pub fn open(path: &Path) -> Result<Vec<Chosen>, CalibrationFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| CalibrationFileError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(path, &text)
}

/// The rule `chosen` (read from `path`) holds for `scanner`; with no scanner named, its
/// only one.
pub fn rule_for<'a>(
    path: &Path,
    chosen: &'a [Chosen],
    scanner: Option<&str>,
) -> Result<&'a Chosen, CalibrationFileError> {
    let names = || {
        chosen
            .iter()
            .map(|c| c.scanner.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let err = |message: String| CalibrationFileError::Scanner {
        path: path.to_path_buf(),
        message,
    };
    match scanner {
        Some(s) => chosen.iter().find(|c| c.scanner == s).ok_or_else(|| {
            err(format!(
                "no calibration for the scanner {s:?} (it has {})",
                names()
            ))
        }),
        None if chosen.len() == 1 => Ok(&chosen[0]),
        None => Err(err(format!(
            "it holds rules for several scanners ({}): name the capture's with --scanner",
            names()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calibration(scanner: &str, chosen: usize) -> Calibration {
        Calibration {
            scanner: scanner.into(),
            materials: vec!["a".into(), "b".into()],
            scores: RULES
                .iter()
                .enumerate()
                .map(|(i, r)| super::super::RuleScore {
                    rule: *r,
                    flags: r.flags(),
                    rel_rmse: 0.1 + i as f64,
                    per_material: vec![0.1, 0.2],
                })
                .collect(),
            chosen,
        }
    }

    const RECORDED: Recorded = Recorded {
        photons: 2000.0,
        seed: 1,
        pairs: 500,
        rank: 64,
    };

    #[test]
    fn written_files_read_back_the_chosen_rules() {
        let text = to_json(
            &[calibration("tac7-30", 3), calibration("tac7-45", 1)],
            &RECORDED,
        );
        let p = Path::new("cal.json");
        let chosen = parse(p, &text).unwrap();
        assert_eq!(chosen.len(), 2);
        assert_eq!(chosen[0].rule, RULES[3]);
        assert_eq!(chosen[1].rule, RULES[1]);
        assert_eq!(
            rule_for(p, &chosen, Some("tac7-45")).unwrap().rule,
            RULES[1]
        );
        let e = rule_for(p, &chosen, None).unwrap_err().to_string();
        assert!(
            e.contains("tac7-30, tac7-45") && e.contains("--scanner"),
            "{e}"
        );
        let e = rule_for(p, &chosen, Some("tac7-60"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"tac7-60\""), "{e}");
        let one = parse(p, &to_json(&[calibration("x.json", 2)], &RECORDED)).unwrap();
        assert_eq!(rule_for(p, &one, None).unwrap().rule, RULES[2]);
    }

    #[test]
    fn bad_files_name_what_is_wrong() {
        let p = Path::new("cal.json");
        let good = to_json(&[calibration("tac7-30", 0)], &RECORDED);
        let cases = [
            ("{", "not a btfgpu-calibration file"),
            (
                &good.replace(FORMAT, "btfgpu-capture") as &str,
                "format is \"btfgpu-capture\"",
            ),
            (
                &good.replace("\"version\": 1", "\"version\": 2"),
                "version 2",
            ),
            (
                &good.replace("\"chosen\": 0", "\"chosen\": 9"),
                "chooses rule 9 of 4",
            ),
            (
                &good.replace("\"name\": \"btf\"", "\"name\": \"btf-new\""),
                "\"btf-new\", which this btfgpu does not know",
            ),
        ];
        for (text, want) in cases {
            let e = parse(p, text).unwrap_err().to_string();
            assert!(
                e.starts_with("cal.json: ") && e.contains(want),
                "{want}: {e}"
            );
        }
        let twice = to_json(
            &[calibration("tac7-30", 0), calibration("tac7-30", 1)],
            &RECORDED,
        );
        let e = parse(p, &twice).unwrap_err().to_string();
        assert!(e.contains("calibrated twice"), "{e}");
        let empty = to_json(&[], &RECORDED);
        let e = parse(p, &empty).unwrap_err().to_string();
        assert!(e.contains("no calibration"), "{e}");
    }
}
