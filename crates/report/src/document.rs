//! The report as one document, rendered to Markdown and to a self-contained
//! HTML page: each part is said once, and the two renderings cannot drift.

use std::fmt::Write as _;
use std::path::Path;

use base64::Engine as _;

use crate::{ReportError, invalid};

/// A part of the report, in reading order.
pub(crate) enum Block {
    /// A section's title.
    Heading(String),
    Paragraph(String),
    /// Short paragraphs one after another (the findings).
    Lines(Vec<String>),
    /// The first column left-aligned, the others numbers.
    Table {
        header: Vec<String>,
        rows: Vec<Vec<String>>,
    },
    /// A PNG in the report's folder, with its caption.
    Figure {
        file: String,
        caption: String,
    },
    /// Figures side by side (the crops of every model).
    Strip(Vec<(String, String)>),
}

pub(crate) struct Document {
    pub title: String,
    pub description: String,
    pub blocks: Vec<Block>,
}

impl Document {
    /// A section: its title and, where not empty, a paragraph.
    pub fn section(&mut self, title: &str, text: &str) {
        self.blocks.push(Block::Heading(title.to_string()));
        if !text.is_empty() {
            self.blocks.push(Block::Paragraph(text.to_string()));
        }
    }

    pub fn markdown(&self) -> String {
        let mut md = format!("# {}\n\n{}\n\n", self.title, self.description);
        for block in &self.blocks {
            match block {
                Block::Heading(title) => writeln!(md, "## {title}\n"),
                Block::Paragraph(text) => writeln!(md, "{text}\n"),
                Block::Lines(lines) => writeln!(md, "{}\n", lines.join("\n")),
                Block::Table { header, rows } => {
                    let align: Vec<&str> = (0..header.len()).map(|i| if i == 0 { "---" } else { "---:" }).collect();
                    let mut table = format!("| {} |\n|{}|\n", header.join(" | "), align.join("|"));
                    for row in rows {
                        let _ = writeln!(table, "| {} |", row.join(" | "));
                    }
                    writeln!(md, "{table}")
                }
                Block::Figure { file, caption } => writeln!(md, "![{caption}]({file})\n"),
                Block::Strip(figures) => writeln!(
                    md,
                    "| {} |\n|{}|\n| {} |\n",
                    figures.iter().map(|(_, c)| c.as_str()).collect::<Vec<_>>().join(" | "),
                    figures.iter().map(|_| "---").collect::<Vec<_>>().join("|"),
                    figures.iter().map(|(f, c)| format!("![{c}]({f})")).collect::<Vec<_>>().join(" | ")
                ),
            }
            .expect("writing to a String");
        }
        md
    }

    /// The page, with every figure of `folder` embedded.
    pub fn html(&self, folder: &Path) -> Result<String, ReportError> {
        let mut html = format!("<h1>{}</h1>\n<p>{}</p>\n", escape(&self.title), escape(&self.description));
        for block in &self.blocks {
            let part = match block {
                Block::Heading(title) => format!("<h2>{}</h2>", escape(title)),
                Block::Paragraph(text) => format!("<p>{}</p>", escape(text)),
                Block::Lines(lines) => lines.iter().map(|line| format!("<p>{}</p>", escape(line))).collect(),
                Block::Table { header, rows } => {
                    let cells = |row: &[String], tag: &str| -> String {
                        row.iter().map(|cell| format!("<{tag}>{}</{tag}>", escape(cell))).collect()
                    };
                    let mut table = format!("<table><tr>{}</tr>\n", cells(header, "th"));
                    for row in rows {
                        let _ = writeln!(table, "<tr>{}</tr>", cells(row, "td"));
                    }
                    table + "</table>"
                }
                Block::Figure { file, caption } => figure(folder, file, caption)?,
                Block::Strip(figures) => {
                    let mut strip = String::from("<div class=\"strip\">\n");
                    for (file, caption) in figures {
                        let _ = writeln!(strip, "{}", figure(folder, file, caption)?);
                    }
                    strip + "</div>"
                }
            };
            html.push_str(&part);
            html.push('\n');
        }
        Ok(format!(
            "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{}</title><style>\
             body{{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222222}}\
             table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:3px 8px;text-align:right}}\
             td:first-child,th:first-child{{text-align:left}}th{{background:#eee}}\
             figure{{display:inline-block;margin:6px;text-align:center}}img{{max-width:100%}}\
             .strip img{{image-rendering:pixelated;width:192px}}</style></head><body>\n{html}</body></html>\n",
            escape(&self.title)
        ))
    }
}

/// A captioned figure with the PNG embedded.
fn figure(folder: &Path, file: &str, caption: &str) -> Result<String, ReportError> {
    let caption = escape(caption);
    let path = folder.join(file);
    let bytes = std::fs::read(&path).map_err(|err| invalid(&path, err.to_string()))?;
    Ok(format!(
        "<figure><img src=\"data:image/png;base64,{}\" alt=\"{caption}\"><figcaption>{caption}</figcaption></figure>",
        base64::engine::general_purpose::STANDARD.encode(bytes)
    ))
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_block_reads_the_same_in_both_renderings() {
        let mut document = Document { title: "A <b> report".into(), description: "Of things.".into(), blocks: vec![] };
        document.section("Scores", "Means & spreads.");
        document.blocks.push(Block::Table {
            header: vec!["Model".into(), "PSNR".into()],
            rows: vec![vec!["noisy".into(), "12.00".into()]],
        });
        document.blocks.push(Block::Lines(vec!["- one".into(), "- two".into()]));
        let md = document.markdown();
        assert_eq!(
            md,
            "# A <b> report\n\nOf things.\n\n## Scores\n\nMeans & spreads.\n\n| Model | PSNR |\n|---|---:|\n\
             | noisy | 12.00 |\n\n- one\n- two\n\n"
        );
        let html = document.html(Path::new(".")).unwrap();
        for part in [
            "<title>A &lt;b&gt; report</title>",
            "<h2>Scores</h2>\n<p>Means &amp; spreads.</p>\n",
            "<table><tr><th>Model</th><th>PSNR</th></tr>\n<tr><td>noisy</td><td>12.00</td></tr>\n</table>\n",
            "<p>- one</p><p>- two</p>\n",
        ] {
            assert!(html.contains(part), "{part} in {html}");
        }
    }
}
