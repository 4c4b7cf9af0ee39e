//! The run catalog: one SQLite table (`runs.sqlite` in the data directory) of every run, its
//! status, configuration snapshot, metrics and size. I/O only through `rusqlite`.

use std::path::Path;

use rusqlite::{params, Connection, OptionalExtension, Row};
use serde::Serialize;
use serde_json::Value;

/// One run as the catalog lists it.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct RunInfo {
    pub id: i64,
    pub name: String,
    /// The operator (client name) who started it.
    pub operator: String,
    /// Unix epoch [s].
    pub started_unix_s: f64,
    pub ended_unix_s: Option<f64>,
    /// `recording`, `completed` or `interrupted` (cut off by a crash; what it recorded stays
    /// readable).
    pub status: String,
    /// Why it stopped: `requested`, `disk_limit`, `total_disk_limit`, `shutdown`,
    /// `write_error: ...`, `crash`.
    pub stop_reason: Option<String>,
    /// The configuration it ran with (the whole `Config` as JSON).
    #[schema(value_type = Object)]
    pub config: Value,
    pub software_version: String,
    pub notes: String,
    pub tags: Vec<String>,
    /// Summary metrics (as the experiment suite's, see `recording::metrics`).
    #[schema(value_type = Object)]
    pub metrics: Value,
    /// The recording's size on disk [bytes].
    pub size_bytes: u64,
    /// Every Nth camera frame is recorded.
    pub frame_every: u32,
    pub ticks: u64,
    pub frames: u64,
    /// Ticks safely on disk: a crash now loses none of them (while recording, those up to
    /// the last chunk written out; once stopped, all).
    pub flushed_ticks: u64,
    /// Ticks the loop could not hand to the recorder (its queue was full); zero expected.
    pub dropped: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum CatalogError {
    #[error("run catalog: {0}")]
    Sql(#[from] rusqlite::Error),
}

/// Filters of `GET /runs`.
#[derive(Clone, Debug, Default)]
pub struct RunFilter {
    pub status: Option<String>,
    pub tag: Option<String>,
    pub operator: Option<String>,
    /// Name contains this (case-insensitive).
    pub name: Option<String>,
    pub since_unix_s: Option<f64>,
    pub until_unix_s: Option<f64>,
    pub limit: Option<u32>,
}

/// What is known when a run starts.
pub struct NewRun<'a> {
    pub name: &'a str,
    pub operator: &'a str,
    pub started_unix_s: f64,
    pub config: &'a Value,
    pub software_version: &'a str,
    pub notes: &'a str,
    pub tags: &'a [String],
    pub frame_every: u32,
}

/// What is known when it ends.
pub struct RunEnd<'a> {
    pub ended_unix_s: f64,
    pub status: &'a str,
    pub reason: &'a str,
    pub metrics: &'a Value,
    pub size_bytes: u64,
    pub ticks: u64,
    pub frames: u64,
    pub dropped: u64,
}

pub struct Catalog {
    db: Connection,
}

/// The catalog's `user_version` once [`Catalog::scrub_secrets`] has rebuilt it.
const SCRUBBED_VERSION: i64 = 1;

const COLUMNS: &str = "id, name, operator, started_unix_s, ended_unix_s, status, stop_reason, \
    config, software_version, notes, tags, metrics, size_bytes, frame_every, ticks, frames, dropped";

fn run_from_row(r: &Row) -> rusqlite::Result<RunInfo> {
    let json = |s: String| serde_json::from_str(&s).unwrap_or(Value::Null);
    Ok(RunInfo {
        id: r.get(0)?,
        name: r.get(1)?,
        operator: r.get(2)?,
        started_unix_s: r.get(3)?,
        ended_unix_s: r.get(4)?,
        status: r.get(5)?,
        stop_reason: r.get(6)?,
        config: json(r.get(7)?),
        software_version: r.get(8)?,
        notes: r.get(9)?,
        tags: serde_json::from_str(&r.get::<_, String>(10)?).unwrap_or_default(),
        metrics: json(r.get(11)?),
        size_bytes: r.get::<_, i64>(12)?.max(0) as u64,
        frame_every: r.get::<_, i64>(13)?.max(1) as u32,
        ticks: r.get::<_, i64>(14)?.max(0) as u64,
        frames: r.get::<_, i64>(15)?.max(0) as u64,
        flushed_ticks: r.get::<_, i64>(14)?.max(0) as u64,
        dropped: r.get::<_, i64>(16)?.max(0) as u64,
    })
}

impl Catalog {
    /// Open (or create) the catalog at `path`.
    pub fn open(path: &Path) -> Result<Catalog, CatalogError> {
        let db = Connection::open(path)?;
        // secure_delete: what an update or a delete frees is overwritten with zeros, so a
        // value replaced (a secret scrubbed, a run deleted) does not linger in free pages.
        db.execute_batch(
            "PRAGMA journal_mode = WAL;
             PRAGMA synchronous = NORMAL;
             PRAGMA secure_delete = ON;
             CREATE TABLE IF NOT EXISTS runs (
                 id INTEGER PRIMARY KEY AUTOINCREMENT,
                 name TEXT NOT NULL,
                 operator TEXT NOT NULL,
                 started_unix_s REAL NOT NULL,
                 ended_unix_s REAL,
                 status TEXT NOT NULL,
                 stop_reason TEXT,
                 config TEXT NOT NULL,
                 software_version TEXT NOT NULL,
                 notes TEXT NOT NULL DEFAULT '',
                 tags TEXT NOT NULL DEFAULT '[]',
                 metrics TEXT NOT NULL DEFAULT '{}',
                 size_bytes INTEGER NOT NULL DEFAULT 0,
                 frame_every INTEGER NOT NULL DEFAULT 1,
                 ticks INTEGER NOT NULL DEFAULT 0,
                 frames INTEGER NOT NULL DEFAULT 0,
                 dropped INTEGER NOT NULL DEFAULT 0
             );",
        )?;
        Ok(Catalog { db })
    }

    pub fn insert(&self, run: &NewRun) -> Result<i64, CatalogError> {
        // The snapshot serialises its secrets redacted; a snapshot built another way is
        // redacted here all the same.
        let mut config = run.config.clone();
        super::scrub::redact(&mut config);
        self.db.execute(
            "INSERT INTO runs (name, operator, started_unix_s, status, config, software_version,
                 notes, tags, frame_every) VALUES (?1, ?2, ?3, 'recording', ?4, ?5, ?6, ?7, ?8)",
            params![
                run.name,
                run.operator,
                run.started_unix_s,
                config.to_string(),
                run.software_version,
                run.notes,
                serde_json::to_string(run.tags).unwrap_or_else(|_| "[]".into()),
                run.frame_every,
            ],
        )?;
        Ok(self.db.last_insert_rowid())
    }

    pub fn finish(&self, id: i64, end: &RunEnd) -> Result<(), CatalogError> {
        self.db.execute(
            "UPDATE runs SET ended_unix_s = ?2, status = ?3, stop_reason = ?4, metrics = ?5,
                 size_bytes = ?6, ticks = ?7, frames = ?8, dropped = ?9 WHERE id = ?1",
            params![
                id,
                end.ended_unix_s,
                end.status,
                end.reason,
                end.metrics.to_string(),
                end.size_bytes as i64,
                end.ticks as i64,
                end.frames as i64,
                end.dropped as i64,
            ],
        )?;
        Ok(())
    }

    /// The size of a run still recording, as it grows.
    pub fn set_size(&self, id: i64, size_bytes: u64) -> Result<(), CatalogError> {
        self.db.execute(
            "UPDATE runs SET size_bytes = ?2 WHERE id = ?1",
            params![id, size_bytes as i64],
        )?;
        Ok(())
    }

    /// Runs still marked `recording` (at start: those a crash cut off).
    pub fn recording(&self) -> Result<Vec<RunInfo>, CatalogError> {
        self.list(&RunFilter {
            status: Some("recording".into()),
            ..RunFilter::default()
        })
    }

    pub fn get(&self, id: i64) -> Result<Option<RunInfo>, CatalogError> {
        Ok(self
            .db
            .query_row(
                &format!("SELECT {COLUMNS} FROM runs WHERE id = ?1"),
                [id],
                run_from_row,
            )
            .optional()?)
    }

    /// Runs, newest first.
    pub fn list(&self, f: &RunFilter) -> Result<Vec<RunInfo>, CatalogError> {
        let mut sql = format!("SELECT {COLUMNS} FROM runs WHERE 1 = 1");
        let mut args: Vec<rusqlite::types::Value> = Vec::new();
        let mut arg = |sql: &mut String, clause: &str, v: rusqlite::types::Value| {
            args.push(v);
            sql.push_str(&clause.replace('?', &format!("?{}", args.len())));
        };
        if let Some(s) = &f.status {
            arg(&mut sql, " AND status = ?", s.clone().into());
        }
        if let Some(o) = &f.operator {
            arg(&mut sql, " AND operator = ?", o.clone().into());
        }
        if let Some(n) = &f.name {
            arg(
                &mut sql,
                " AND lower(name) LIKE ?",
                format!("%{}%", n.to_lowercase()).into(),
            );
        }
        if let Some(t) = &f.tag {
            let quoted = serde_json::to_string(t).unwrap_or_default();
            arg(&mut sql, " AND instr(tags, ?) > 0", quoted.into());
        }
        if let Some(s) = f.since_unix_s {
            arg(&mut sql, " AND started_unix_s >= ?", s.into());
        }
        if let Some(u) = f.until_unix_s {
            arg(&mut sql, " AND started_unix_s <= ?", u.into());
        }
        sql.push_str(" ORDER BY id DESC");
        if let Some(l) = f.limit {
            sql.push_str(&format!(" LIMIT {l}"));
        }
        let mut stmt = self.db.prepare(&sql)?;
        let rows = stmt.query_map(rusqlite::params_from_iter(args), run_from_row)?;
        Ok(rows.collect::<Result<Vec<_>, _>>()?)
    }

    /// Change the notes and/or the tags; false when there is no such run.
    pub fn patch(
        &self,
        id: i64,
        notes: Option<&str>,
        tags: Option<&[String]>,
    ) -> Result<bool, CatalogError> {
        let mut n = 0;
        if let Some(notes) = notes {
            n = self.db.execute(
                "UPDATE runs SET notes = ?2 WHERE id = ?1",
                params![id, notes],
            )?;
        }
        if let Some(tags) = tags {
            let text = serde_json::to_string(tags).unwrap_or_else(|_| "[]".into());
            n = self
                .db
                .execute("UPDATE runs SET tags = ?2 WHERE id = ?1", params![id, text])?;
        }
        if notes.is_none() && tags.is_none() {
            return Ok(self.get(id)?.is_some());
        }
        Ok(n > 0)
    }

    pub fn delete(&self, id: i64) -> Result<bool, CatalogError> {
        Ok(self.db.execute("DELETE FROM runs WHERE id = ?1", [id])? > 0)
    }

    /// Rewrite every run's configuration snapshot that holds a secret in clear (as versions
    /// before the secrets were redacted wrote them) with it redacted; how many runs changed.
    /// The first time (the catalog's `user_version` below 1), and whenever a row changed, the
    /// database is rebuilt (`VACUUM`) and its write-ahead log truncated: the old values' bytes
    /// could otherwise survive in free pages, in a page's unused space (a run deleted by an
    /// earlier version) or in the log.
    pub fn scrub_secrets(&self) -> Result<usize, CatalogError> {
        let rows: Vec<(i64, String)> = {
            let mut stmt = self.db.prepare("SELECT id, config FROM runs")?;
            let rows = stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?;
            rows.collect::<Result<_, _>>()?
        };
        let mut changed = 0;
        for (id, text) in rows {
            let Ok(mut config) = serde_json::from_str::<Value>(&text) else {
                continue;
            };
            if super::scrub::redact(&mut config) > 0 {
                self.db.execute(
                    "UPDATE runs SET config = ?2 WHERE id = ?1",
                    params![id, config.to_string()],
                )?;
                changed += 1;
            }
        }
        let version: i64 = self.db.query_row("PRAGMA user_version", [], |r| r.get(0))?;
        if changed > 0 || version < SCRUBBED_VERSION {
            self.db.execute_batch("VACUUM;")?;
            self.db
                .query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()))?;
            self.db
                .execute_batch(&format!("PRAGMA user_version = {SCRUBBED_VERSION};"))?;
            self.db
                .query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()))?;
        }
        Ok(changed)
    }

    /// The size of every recording together [bytes].
    pub fn total_bytes(&self) -> Result<u64, CatalogError> {
        let total: i64 =
            self.db
                .query_row("SELECT COALESCE(SUM(size_bytes), 0) FROM runs", [], |r| {
                    r.get(0)
                })?;
        Ok(total.max(0) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn runs_are_kept_filtered_patched_and_deleted() {
        let dir = tempfile::tempdir().unwrap();
        let c = Catalog::open(&dir.path().join("runs.sqlite")).unwrap();
        let config = json!({"loop": {"rate_hz": 30.0}});
        let tags = vec!["circle".to_string()];
        let new = |name| NewRun {
            name,
            operator: "alice",
            started_unix_s: 10.0,
            config: &config,
            software_version: "0.1.0",
            notes: "",
            tags: &tags,
            frame_every: 2,
        };
        let a = c.insert(&new("first circle")).unwrap();
        let b = c.insert(&new("square")).unwrap();
        assert_eq!(c.recording().unwrap().len(), 2);
        c.finish(
            a,
            &RunEnd {
                ended_unix_s: 20.0,
                status: "completed",
                reason: "requested",
                metrics: &json!({"rms_cross_track_um": 1.5}),
                size_bytes: 1000,
                ticks: 300,
                frames: 150,
                dropped: 0,
            },
        )
        .unwrap();
        let run = c.get(a).unwrap().unwrap();
        assert_eq!(
            (run.status.as_str(), run.ticks, run.frame_every),
            ("completed", 300, 2)
        );
        assert_eq!(run.config["loop"]["rate_hz"], 30.0);
        let circles = c
            .list(&RunFilter {
                name: Some("CIRCLE".into()),
                ..RunFilter::default()
            })
            .unwrap();
        assert_eq!(circles.iter().map(|r| r.id).collect::<Vec<_>>(), vec![a]);
        assert!(c
            .patch(b, Some("wobbly"), Some(&["x".to_string()]))
            .unwrap());
        let tagged = c
            .list(&RunFilter {
                tag: Some("x".into()),
                ..RunFilter::default()
            })
            .unwrap();
        assert_eq!(tagged.len(), 1);
        assert_eq!(tagged[0].notes, "wobbly");
        assert_eq!(c.total_bytes().unwrap(), 1000);
        assert!(c.delete(a).unwrap());
        assert!(!c.delete(a).unwrap());
        assert!(!c.patch(a, Some("gone"), None).unwrap());
    }
}
