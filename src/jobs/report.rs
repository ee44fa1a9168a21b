//! `report`: a results folder's tables and plots made again from its episode records
//! (`episodes.jsonl`), keeping the header of its `table.json` (suite, machine, notes,
//! provenance): every number re-derives from the records, and tables made before a statistic
//! existed get it (the paired comparisons).

use std::path::Path;

use crate::error::{Error, Result};
use crate::eval::{report, stats};

pub fn run(dir: &Path) -> Result<()> {
    let tp = dir.join("table.json");
    let mut table: report::Table = serde_json::from_str(&crate::error::read_text(&tp)?).map_err(|e| Error::Parse { path: tp.clone(), message: e.to_string() })?;
    let records = report::read_records(&dir.join("episodes.jsonl"))?;
    let rows = report::rows(&records);
    if rows != table.rows {
        println!("note: the rows recomputed from the records differ from {}'s; the records win", tp.display());
    }
    table.rows = rows;
    table.comparisons = stats::against_first(&records);
    table.by_training_seed = report::by_training_seed(&records);
    report::write(dir, &table)?;
    print!("{}", report::markdown(&table));
    println!("\nwritten to {}", dir.display());
    Ok(())
}
