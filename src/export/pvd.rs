//! ParaView data collections (`.pvd`): a tiny XML index of data files by time step and part.
//! ParaView's PVD reader shows the parts of a time step as the blocks of one multiblock data
//! set and steps through the time steps with its time slider. `vtkio` does not write this
//! format; it is a handful of lines, written here.

use std::fmt::Write as _;
use std::path::Path;

use super::ExportError;
use crate::store::write_atomic;

/// One entry of a collection: the file of one part at one time step.
#[derive(Debug, Clone, PartialEq)]
pub struct PvdEntry {
    /// Time step value (the simulated time in s, or an index where times coincide).
    pub timestep: f64,
    /// Part number within the time step (the block index in ParaView).
    pub part: u32,
    /// Block name shown by ParaView.
    pub name: String,
    /// Path of the data file relative to the `.pvd` file, with `/` separators.
    pub file: String,
}

/// Escapes the five XML special characters of an attribute value.
fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    out
}

/// The text of a collection of `entries` (in the order given).
pub fn collection_text(entries: &[PvdEntry]) -> String {
    let mut text = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" \
         byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for e in entries {
        // `{:?}` is the shortest decimal that reads back to the same double.
        let _ = writeln!(
            text,
            "    <DataSet timestep=\"{:?}\" group=\"\" part=\"{}\" name=\"{}\" file=\"{}\"/>",
            e.timestep,
            e.part,
            escape(&e.name),
            escape(&e.file)
        );
    }
    text.push_str("  </Collection>\n</VTKFile>\n");
    text
}

/// Writes a collection atomically to `path`.
pub fn write_collection(path: &Path, entries: &[PvdEntry]) -> Result<(), ExportError> {
    write_atomic(path, collection_text(entries).as_bytes())?;
    Ok(())
}

/// Time step values for states at simulated times `times`: the times themselves when they are
/// all distinct, otherwise 0, 1, 2, … in the given order (so that no state hides another on
/// ParaView's time slider).
pub fn timesteps(times: &[f64]) -> Vec<f64> {
    let mut sorted: Vec<f64> = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    let distinct = sorted.windows(2).all(|w| w[0] != w[1]) && times.iter().all(|t| t.is_finite());
    if distinct {
        times.to_vec()
    } else {
        (0..times.len()).map(|k| k as f64).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn export_pvd_lists_entries_and_escapes() {
        let text = collection_text(&[PvdEntry {
            timestep: 0.1,
            part: 2,
            name: "a<b".into(),
            file: "pre/x&y.vtp".into(),
        }]);
        assert!(text.contains(
            r#"<DataSet timestep="0.1" group="" part="2" name="a&lt;b" file="pre/x&amp;y.vtp"/>"#
        ));
        assert!(text.starts_with("<?xml") && text.ends_with("</VTKFile>\n"));
    }

    #[test]
    fn export_timesteps_fall_back_to_indices_when_times_coincide() {
        assert_eq!(timesteps(&[1.0, 2.5, 2.0]), [1.0, 2.5, 2.0]);
        assert_eq!(timesteps(&[1.0, 2.0, 2.0]), [0.0, 1.0, 2.0]);
    }
}
