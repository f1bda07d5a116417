//! The one rule of every free-text label (station, operator, model, revision) and token name,
//! and what tells two of them apart: written here once, beside [`Label`], and applied by every
//! front end through it. The OpenAPI pattern ([`label_pattern`]) is derived from the same
//! predicates, so the spec states exactly what the parser refuses.
//!
//! A label is NFC-normalised (Unicode Normalization Form C) before it is compared or stored,
//! so `é` typed as `e` + U+0301 and as U+00E9 is one label. It is refused when it holds:
//! - a control character (general category Cc: C0, DEL, C1);
//! - a format character (general category Cf: U+00AD soft hyphen, U+200B zero width space,
//!   U+2060 word joiner, U+FEFF, the bidirectional controls, ...), which display as nothing
//!   or rearrange the text around them, so that two different labels look the same;
//! - a line or paragraph separator (U+2028, U+2029);
//! - white space at its start or end (`admin1 ` looks like `admin1`);
//!
//! and when it is `.` or `..`, which a browser resolves as a path step in a dashboard link.
//!
//! Look-alikes that survive these (U+2010 for `-`, a Cyrillic `а` for a Latin `a`) are told
//! apart by [`LookAlike`]: UTS #39's confusable skeleton, of the name and of its lower-cased
//! form. Models and token names refuse a new name that looks like an existing one.
//!
//! Labels stored before this rule (2026-12-24) are left as they were written: reads never
//! re-check stored rows, so they stay readable and listable (docs/operations.md, "Labels").

use crate::service::error::ServiceError;
use std::sync::LazyLock;
use unicode_normalization::UnicodeNormalization;
use unicode_properties::{GeneralCategory, UnicodeGeneralCategory};

/// The longest label, characters (after NFC).
pub const LABEL_MAX_CHARS: usize = 128;

/// What a label may not hold anywhere: control (Cc) and format (Cf) characters, and the line
/// and paragraph separators (Zl, Zp).
pub fn forbidden_anywhere(c: char) -> bool {
    matches!(
        c.general_category(),
        GeneralCategory::Control
            | GeneralCategory::Format
            | GeneralCategory::LineSeparator
            | GeneralCategory::ParagraphSeparator
    ) || c.is_control()
}

/// What a label may not start or end with: [`forbidden_anywhere`], and white space.
pub fn forbidden_at_ends(c: char) -> bool {
    forbidden_anywhere(c) || c.is_whitespace()
}

/// Unicode's Bidi_Control characters (all of general category Cf): named apart in the error,
/// since they make text display as other text (`st1` + RLO + `7` looks like another station).
fn is_bidi_control(c: char) -> bool {
    matches!(c, '\u{061C}' | '\u{200E}' | '\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}')
}

/// The human statement of the rule, for the API's descriptions and error messages.
pub const LABEL_RULE: &str = "1 to 128 characters after Unicode NFC normalisation (the stored \
     and compared form); no control (Cc), format (Cf: soft hyphen, zero-width and \
     bidirectional controls, ...) or line/paragraph separator characters; no white space at \
     the start or end; not `.` or `..`";

/// `value`, the parameter `name`, NFC-normalised, or which part of the rule it breaks.
pub fn normalise(name: &str, value: &str) -> Result<String, String> {
    if let Some(c) = value.chars().find(|&c| forbidden_anywhere(c)) {
        let kind = if is_bidi_control(c) {
            "a bidirectional control character, which can make it display as other text"
        } else if c.is_control() {
            "a control character"
        } else if c.general_category() == GeneralCategory::Format {
            "a format character (general category Cf), which displays as nothing and makes it \
             look like another"
        } else {
            "a line or paragraph separator"
        };
        return Err(format!("{name} contains U+{:04X}, {kind}", c as u32));
    }
    let nfc: String = value.nfc().collect();
    let chars = nfc.chars().count();
    if chars == 0 {
        return Err(format!(
            "{name} is empty; it needs 1 to {LABEL_MAX_CHARS} characters"
        ));
    }
    if chars > LABEL_MAX_CHARS {
        return Err(format!(
            "{name} is {chars} characters long; at most {LABEL_MAX_CHARS} are allowed"
        ));
    }
    let (first, last) = (nfc.chars().next(), nfc.chars().next_back());
    if first.is_some_and(forbidden_at_ends) || last.is_some_and(forbidden_at_ends) {
        return Err(format!(
            "{name} {value:?} starts or ends with white space, which makes it look like \
             another; remove it"
        ));
    }
    if nfc == "." || nfc == ".." {
        return Err(format!(
            "{name} must not be {nfc:?}, which a link resolves as a path step"
        ));
    }
    Ok(nfc)
}

/// A free-text label (station, operator, model, revision) by the rule of this module.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Label(String);

impl Label {
    /// The label `value` of the parameter `name`; an absent or empty value is no label.
    pub fn parse(name: &str, value: Option<String>) -> Result<Option<Label>, ServiceError> {
        match value {
            None => Ok(None),
            Some(v) if v.is_empty() => Ok(None),
            Some(v) => Ok(Some(Label::required(name, v)?)),
        }
    }

    /// A label that must be there (a model name in a path or body).
    pub fn required(name: &str, value: String) -> Result<Label, ServiceError> {
        normalise(name, &value)
            .map(Label)
            .map_err(ServiceError::Invalid)
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    pub fn into_string(self) -> String {
        self.0
    }
}

impl std::fmt::Display for Label {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The forms in which two names are compared for looking alike: the UTS #39 confusable
/// skeleton of the name (`LIM‐300` with U+2010 and `LIM-300`; Cyrillic `аdmin1` and `admin1`),
/// and that of its lower-cased form (`mg-300` and `MG-300`). Both, because lower-casing first
/// would part what the skeleton joins (`0` and `O` share a skeleton; `0` and `o` do not).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LookAlike {
    skeleton: String,
    folded: String,
}

impl LookAlike {
    pub fn of(name: &str) -> Self {
        LookAlike {
            skeleton: unicode_security::skeleton(name).collect(),
            folded: unicode_security::skeleton(&name.to_lowercase()).collect(),
        }
    }

    /// `other` is a different name that a reader could take for this one.
    pub fn confusable_with(&self, name: &str, other: &str) -> bool {
        if name == other {
            return false;
        }
        let other = LookAlike::of(other);
        self.skeleton == other.skeleton || self.folded == other.folded
    }
}

/// The rule a new model or token name must keep beside the existing ones: not a look-alike of
/// another ([`LookAlike`]). What the store applies to every existing name under its lock.
pub fn clash_with(name: &str) -> impl Fn(&str) -> bool + Send + Sync + '_ {
    let key = LookAlike::of(name);
    move |existing: &str| key.confusable_with(name, existing)
}

/// The most close names an error suggests.
pub const CLOSEST_SHOWN: usize = 5;

/// The names of `known` closest to `name`, closest first, at most [`CLOSEST_SHOWN`]: by the
/// edit distance (Levenshtein, in characters) of their lower-cased skeletons, within a third of
/// the name's length (at least 2), so `MG300` finds `MG-300` and `LIM‐300` finds `LIM-300`
/// (distance 0), and a name like no other finds none.
pub fn closest<'a>(name: &str, known: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    let target = LookAlike::of(name).folded;
    let bound = (target.chars().count() / 3).max(2);
    let mut near: Vec<(usize, &str)> = known
        .into_iter()
        .filter(|k| *k != name)
        .map(|k| (strsim::levenshtein(&target, &LookAlike::of(k).folded), k))
        .filter(|(d, _)| *d <= bound)
        .collect();
    near.sort();
    near.into_iter()
        .take(CLOSEST_SHOWN)
        .map(|(_, k)| k.to_string())
        .collect()
}

/// `names` as a quoted list for a message (`"A", "B"`), or `none`.
pub fn quoted_list(names: &[String]) -> String {
    if names.is_empty() {
        return "none".into();
    }
    names
        .iter()
        .map(|n| format!("{n:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The JSON Schema pattern of a label, built from [`forbidden_anywhere`] and
/// [`forbidden_at_ends`] over every code point, so it says what the parser refuses and
/// nothing else (length aside: `minLength`/`maxLength`). Without lookarounds, which not every
/// pattern engine has: one allowed character other than `.`; two, not `..`; or three or more,
/// the first and last not white space. Or nothing: an empty optional label is no label (a
/// required one has `minLength` 1).
pub fn label_pattern() -> &'static str {
    static PATTERN: LazyLock<String> = LazyLock::new(|| {
        let anywhere = class(forbidden_anywhere);
        let ends = class(forbidden_at_ends);
        let no_dot = class(|c| c == '.' || forbidden_at_ends(c));
        format!(
            "^(?:[^{no_dot}]|\\.[^{no_dot}]|[^{no_dot}][^{ends}]|[^{ends}][^{anywhere}]+[^{ends}])?$"
        )
    });
    &PATTERN
}

/// The ranges of code points for which `forbidden` holds, as the inside of a character class:
/// `\uXXXX` escapes in the Basic Multilingual Plane, the characters themselves above it (JSON
/// Schema's ECMA-262 and Python's `re` read both so).
fn class(forbidden: impl Fn(char) -> bool) -> String {
    let mut out = String::new();
    let mut run: Option<(char, char)> = None;
    let flush = |run: (char, char), out: &mut String| {
        let one = |c: char, out: &mut String| {
            if (c as u32) <= 0xFFFF {
                out.push_str(&format!("\\u{:04X}", c as u32));
            } else {
                out.push(c);
            }
        };
        one(run.0, out);
        if run.1 != run.0 {
            out.push('-');
            one(run.1, out);
        }
    };
    for c in (0..=0x10FFFFu32).filter_map(char::from_u32) {
        if forbidden(c) {
            run = match run {
                Some((start, end)) if end as u32 + 1 == c as u32 => Some((start, c)),
                Some(done) => {
                    flush(done, &mut out);
                    Some((c, c))
                }
                None => Some((c, c)),
            };
        }
    }
    if let Some(done) = run {
        flush(done, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parsed(s: &str) -> Result<String, String> {
        normalise("model", s)
    }

    #[test]
    fn labels_are_nfc_and_refuse_what_hides_or_moves() {
        assert_eq!(parsed("LIM-300").unwrap(), "LIM-300");
        assert_eq!(parsed("Cafe\u{301}").unwrap(), "Caf\u{e9}");
        assert_eq!(parsed("a b").unwrap(), "a b");
        assert_eq!(parsed("...").unwrap(), "...");
        assert_eq!(parsed(".a").unwrap(), ".a");
        for (bad, says) in [
            ("LIM-300\u{200B}", "U+200B, a format character"),
            ("LIM\u{AD}300", "U+00AD, a format character"),
            ("LIM\u{2060}300", "U+2060"),
            ("\u{FEFF}LIM", "U+FEFF"),
            ("st1\u{202E}7", "bidirectional control"),
            ("a\nb", "control character"),
            ("a\u{2028}b", "line or paragraph separator"),
            ("admin1 ", "white space"),
            (" admin1", "white space"),
            ("admin1\u{3000}", "white space"),
            (".", "path step"),
            ("..", "path step"),
            ("", "empty"),
            (&"x".repeat(129), "129 characters"),
        ] {
            let e = parsed(bad).unwrap_err();
            assert!(e.contains(says), "{bad:?}: {e}");
        }
    }

    #[test]
    fn the_pattern_agrees_with_the_parser() {
        let pattern = regex::Regex::new(label_pattern()).unwrap();
        let samples = [
            "LIM-300",
            "a",
            "ab",
            ".a",
            "a.",
            "...",
            "a b",
            "Caf\u{e9}",
            "\u{1F600}x",
            ".",
            "..",
            " a",
            "a ",
            "a\u{200B}",
            "a\u{AD}b",
            "a\u{E0001}b",
            "a\tb",
            "\u{A0}a",
            "a\u{2029}b",
            "\u{1D173}",
            "x\u{85}y",
        ];
        for s in samples {
            assert_eq!(
                pattern.is_match(s),
                parsed(s).is_ok(),
                "{s:?}: the pattern and the parser differ"
            );
        }
        // Empty: no label where one is optional (`Label::parse`); `minLength` 1 where required.
        assert!(pattern.is_match(""));
        assert_eq!(Label::parse("station", Some(String::new())).unwrap(), None);
        for s in [".", ".."] {
            assert!(!pattern.is_match(s));
        }
        // Every single character, and each between two letters and at either end.
        for c in (0..=0x10FFFFu32).filter_map(char::from_u32).step_by(7) {
            for s in [
                c.to_string(),
                format!("a{c}b"),
                format!("{c}ab"),
                format!("ab{c}"),
            ] {
                // NFC can change a string (a combining mark joins its letter): the pattern
                // speaks of the string as sent, the parser of its NFC form; they agree on
                // every string that is its own NFC.
                if s.nfc().collect::<String>() != s {
                    continue;
                }
                assert_eq!(pattern.is_match(&s), parsed(&s).is_ok(), "{s:?}");
            }
        }
    }

    #[test]
    fn look_alikes_share_a_skeleton() {
        let lim = LookAlike::of("LIM-300");
        for twin in ["LIM\u{2010}300", "LIM\u{2011}300", "lim-300", "LIM-3OO"] {
            assert!(lim.confusable_with("LIM-300", twin), "{twin:?}");
        }
        assert!(!lim.confusable_with("LIM-300", "LIM-300"));
        assert!(!lim.confusable_with("LIM-300", "LIM-301"));
        let admin = LookAlike::of("admin1");
        assert!(admin.confusable_with("admin1", "\u{430}dmin1"));
        assert!(admin.confusable_with("admin1", "admin\u{217C}"));
        assert!(!admin.confusable_with("admin1", "admin2"));
    }

    #[test]
    fn the_closest_names_come_first_and_few() {
        let known = ["MG-300", "LIM-300", "MG-3000", "XYZ", "MG-301", "LIM-301"];
        assert_eq!(closest("MG300", known), vec!["MG-300", "MG-3000", "MG-301"]);
        assert_eq!(closest("LIM\u{2010}300", known)[0], "LIM-300");
        assert!(closest("QQQQQQQQQQ", known).is_empty());
        assert!(closest("MG-3", ["MG-1"; 20]).len() <= CLOSEST_SHOWN);
    }
}
