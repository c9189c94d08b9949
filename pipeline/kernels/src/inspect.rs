//! `larc inspect`: what an MCAP file, a larc Parquet table or a run folder holds.

use std::path::Path;

use serde_json::json;

use larc_ingest::mcap_source;
use larc_io::tables;

use crate::{Error, Result};

/// The description as JSON (printed as text or with `--json`).
pub fn inspect(path: &Path) -> Result<serde_json::Value> {
    let meta = std::fs::metadata(path).map_err(|source| Error::Open {
        path: path.to_path_buf(),
        source,
    })?;
    if meta.is_dir() {
        return inspect_folder(path);
    }
    if mcap_source::is_mcap(path) {
        let summary = mcap_source::summarize(path)?;
        return Ok(json!({"kind": "mcap", "mcap": summary}));
    }
    if is_parquet(path) {
        return inspect_table(path);
    }
    Err(Error::UnknownFileKind {
        path: path.to_path_buf(),
    })
}

fn is_parquet(path: &Path) -> bool {
    use std::io::Read;
    let mut magic = [0u8; 4];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut magic))
        .map(|_| &magic == b"PAR1")
        .unwrap_or(false)
}

fn inspect_table(path: &Path) -> Result<serde_json::Value> {
    let (provenance, rows, schema) = tables::peek(path)?;
    let columns: Vec<_> = schema
        .fields()
        .iter()
        .map(|f| json!({"name": f.name(), "type": f.data_type().to_string()}))
        .collect();
    let valid = provenance.as_ref().map(|p| {
        larc_schemas::validate(p.table, &schema, &path.display().to_string())
            .map_err(|e| e.to_string())
    });
    Ok(json!({
        "kind": "table",
        "path": path.display().to_string(),
        "rows": rows,
        "bytes": std::fs::metadata(path).map(|m| m.len()).unwrap_or(0),
        "table": provenance.as_ref().map(|p| p.table.name()),
        "schema_version": provenance.as_ref().map(|p| p.schema_version),
        "stage": provenance.as_ref().map(|p| p.stage.clone()),
        "larc_version": provenance.as_ref().map(|p| p.larc_version.clone()),
        "params": provenance.as_ref().map(|p| p.params.clone()),
        "inputs": provenance.as_ref().map(|p| p.inputs.clone()),
        "traversals": provenance.as_ref().map(|p| p.traversals.clone()),
        "extra": provenance.as_ref().map(|p| p.extra.clone()),
        "valid": match valid { Some(Ok(())) => json!(true), Some(Err(e)) => json!(e), None => json!("no larc metadata") },
        "columns": columns,
    }))
}

fn inspect_folder(path: &Path) -> Result<serde_json::Value> {
    let manifest = path.join("manifest.json");
    let mut tables = Vec::new();
    let mut entries: Vec<_> = std::fs::read_dir(path)
        .map_err(Error::Io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    for p in entries {
        if p.is_file() && is_parquet(&p) {
            match inspect_table(&p) {
                Ok(v) => tables.push(json!({"path": p.display().to_string(), "table": v["table"], "rows": v["rows"], "stage": v["stage"]})),
                Err(e) => tables.push(json!({"path": p.display().to_string(), "error": e.to_string()})),
            }
        }
    }
    let manifest = if manifest.is_file() {
        let text = std::fs::read_to_string(&manifest).map_err(Error::Io)?;
        Some(
            serde_json::from_str::<serde_json::Value>(&text).map_err(|source| {
                Error::ManifestNotJson {
                    path: manifest.clone(),
                    source,
                }
            })?,
        )
    } else {
        None
    };
    Ok(
        json!({"kind": "folder", "path": path.display().to_string(), "manifest": manifest, "tables": tables}),
    )
}

/// A human-readable rendering of [`inspect`]'s JSON.
pub fn render(v: &serde_json::Value) -> String {
    let mut out = String::new();
    let s = |v: &serde_json::Value| {
        v.as_str()
            .map(str::to_owned)
            .unwrap_or_else(|| v.to_string())
    };
    match v["kind"].as_str() {
        Some("mcap") => {
            let m = &v["mcap"];
            out += &format!(
                "{} (MCAP, {} bytes, {})\n",
                s(&m["path"]),
                m["bytes"],
                if m["indexed"].as_bool() == Some(true) {
                    "indexed"
                } else {
                    "no index"
                }
            );
            out += &format!(
                "messages: {}  time: {} .. {} ns\n",
                m["messages"], m["start_ns"], m["end_ns"]
            );
            out += &format!("chunks: {}\n", m["chunks"]);
            out += "channels:\n";
            for c in m["channels"].as_array().into_iter().flatten() {
                out += &format!(
                    "  [{}] {}  {} ({}), {} encoding, {} messages\n      larc: {}\n",
                    c["id"],
                    s(&c["topic"]),
                    s(&c["schema"]),
                    s(&c["schema_encoding"]),
                    s(&c["message_encoding"]),
                    c["messages"],
                    s(&c["larc"])
                );
            }
            for p in m["problems"].as_array().into_iter().flatten() {
                out += &format!("problem: {}\n", s(p));
            }
        }
        Some("table") => {
            out += &format!(
                "{}: larc `{}` table, schema version {}, {} rows, {} bytes\n",
                s(&v["path"]),
                s(&v["table"]),
                v["schema_version"],
                v["rows"],
                v["bytes"]
            );
            out += &format!(
                "written by stage `{}` of larc {}\n",
                s(&v["stage"]),
                s(&v["larc_version"])
            );
            out += &format!("params: {}\n", v["params"]);
            out += &format!("traversals (frames): {}\n", v["traversals"]);
            for i in v["inputs"].as_array().into_iter().flatten() {
                out += &format!("input: {} {}\n", s(&i["name"]), s(&i["hash"]));
            }
            if let Some(extra) = v["extra"].as_object() {
                for (k, e) in extra {
                    let text = s(e);
                    let short = if text.len() > 200 {
                        format!(
                            "{}… ({} bytes)",
                            &text[..text
                                .char_indices()
                                .nth(200)
                                .map(|(i, _)| i)
                                .unwrap_or(text.len())],
                            text.len()
                        )
                    } else {
                        text
                    };
                    out += &format!("larc.{k}: {short}\n");
                }
            }
            out += &format!("schema valid: {}\n", v["valid"]);
            out += "columns:";
            for c in v["columns"].as_array().into_iter().flatten() {
                out += &format!(" {} ({}),", s(&c["name"]), s(&c["type"]));
            }
            out.pop();
            out.push('\n');
        }
        _ => {
            out += &format!("{} (folder)\n", s(&v["path"]));
            if !v["manifest"].is_null() {
                out += "run manifest present\n";
            }
            for t in v["tables"].as_array().into_iter().flatten() {
                out += &format!(
                    "  {}  {} rows  ({})\n",
                    s(&t["path"]),
                    t["rows"],
                    s(&t["table"])
                );
            }
        }
    }
    out
}
