//! The CityNav action vocabulary with composite (grouped) tokens: parsing decoded text into
//! primitive actions, compressing primitive sequences into grouped tokens, and expanding back.

use std::fmt;

/// CityNav's primitive actions, in the benchmark code's index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Primitive {
    Stop = 0,
    Forward = 1,
    TurnRight = 2,
    TurnLeft = 3,
    Up = 4,
    Down = 5,
}

impl Primitive {
    pub const ALL: [Primitive; 6] = [
        Primitive::Stop,
        Primitive::Forward,
        Primitive::TurnRight,
        Primitive::TurnLeft,
        Primitive::Up,
        Primitive::Down,
    ];

    pub fn index(self) -> i64 {
        self as i64
    }

    pub fn from_index(i: i64) -> Option<Primitive> {
        Primitive::ALL.into_iter().find(|p| p.index() == i)
    }

    /// The word inside the token's brackets: `[Forward]`, `[Right]`, `[Up x4]`, ….
    pub fn word(self) -> &'static str {
        match self {
            Primitive::Stop => "Stop",
            Primitive::Forward => "Forward",
            Primitive::TurnRight => "Right",
            Primitive::TurnLeft => "Left",
            Primitive::Up => "Up",
            Primitive::Down => "Down",
        }
    }

    /// The configuration name (`"forward"`, `"right"`, …).
    pub fn config_name(self) -> &'static str {
        match self {
            Primitive::Stop => "stop",
            Primitive::Forward => "forward",
            Primitive::TurnRight => "right",
            Primitive::TurnLeft => "left",
            Primitive::Up => "up",
            Primitive::Down => "down",
        }
    }

    pub fn from_config_name(name: &str) -> Option<Primitive> {
        Primitive::ALL.into_iter().find(|p| p.config_name() == name)
    }

    /// Names the repair rule also accepts, lower case (the paper's "MOVE FORWARD", "GO UP", …).
    fn aliases(self) -> &'static [&'static str] {
        match self {
            Primitive::Stop => &["stop"],
            Primitive::Forward => &["forward", "move forward", "go forward"],
            Primitive::TurnRight => &["right", "turn right"],
            Primitive::TurnLeft => &["left", "turn left"],
            Primitive::Up => &["up", "go up", "ascend"],
            Primitive::Down => &["down", "go down", "descend"],
        }
    }
}

/// One token of the vocabulary: `repeat` times `primitive`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Token {
    pub text: String,
    pub primitive: Primitive,
    pub repeat: u32,
}

/// Tokens 0..=5 are the primitives in CityNav order; composites follow in configuration order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Vocabulary {
    tokens: Vec<Token>,
}

/// How decoded text that is not a clean token sequence is handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnInvalid {
    Error,
    Repair,
}

/// A parse that failed under [`OnInvalid::Error`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    pub message: String,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

/// The result of parsing decoded text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Parsed {
    /// Vocabulary indices, in text order.
    pub tokens: Vec<usize>,
    /// Whether the repair rule changed anything (skipped text, normalised spelling, fallback).
    pub repaired: bool,
}

impl Vocabulary {
    /// The primitives plus `composites` (primitive, repeat ≥ 2). The caller validates uniqueness.
    pub fn new(composites: &[(Primitive, u32)]) -> Vocabulary {
        let mut tokens: Vec<Token> = Primitive::ALL
            .iter()
            .map(|&p| Token {
                text: format!("[{}]", p.word()),
                primitive: p,
                repeat: 1,
            })
            .collect();
        tokens.extend(composites.iter().map(|&(p, n)| Token {
            text: format!("[{} x{n}]", p.word()),
            primitive: p,
            repeat: n,
        }));
        Vocabulary { tokens }
    }

    /// CityNav with the paper's composites: UP×4, DOWN×4, FORWARD×2.
    pub fn paper_default() -> Vocabulary {
        Vocabulary::new(&[
            (Primitive::Up, 4),
            (Primitive::Down, 4),
            (Primitive::Forward, 2),
        ])
    }

    pub fn tokens(&self) -> &[Token] {
        &self.tokens
    }

    pub fn len(&self) -> usize {
        self.tokens.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tokens.is_empty()
    }

    /// The exact token text → index (what constrained decoding may emit).
    pub fn index_of(&self, text: &str) -> Option<usize> {
        self.tokens.iter().position(|t| t.text == text)
    }

    fn index_of_action(&self, p: Primitive, repeat: u32) -> Option<usize> {
        self.tokens
            .iter()
            .position(|t| t.primitive == p && t.repeat == repeat)
    }

    fn allowed_list(&self) -> String {
        self.tokens
            .iter()
            .map(|t| t.text.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Reads the inside of a bracket leniently: case-insensitive, whitespace collapsed, a repeat
    /// written `x4`, `X4`, `×4`, `*4` or `x 4`, and the aliases of each primitive.
    fn lenient(&self, inner: &str) -> Option<usize> {
        let lower = inner.to_lowercase().replace(['×', '*'], "x");
        let words: Vec<&str> = lower.split_whitespace().collect();
        let joined = words.join(" ");
        let (name, repeat) = match joined.rsplit_once(' ') {
            Some((head, tail)) if tail.starts_with('x') && tail[1..].parse::<u32>().is_ok() => {
                (head.to_string(), tail[1..].parse::<u32>().ok()?)
            }
            Some((head, tail)) if head.ends_with(" x") || head == "x" => {
                let n = tail.parse::<u32>().ok()?;
                (head.trim_end_matches('x').trim_end().to_string(), n)
            }
            _ => (joined.clone(), 1),
        };
        let p = Primitive::ALL
            .into_iter()
            .find(|p| p.aliases().contains(&name.as_str()))?;
        self.index_of_action(p, repeat)
    }

    /// Parses decoded text into tokens.
    ///
    /// Strict (`OnInvalid::Error`): the text, trimmed, must be one or more exact tokens separated by
    /// optional whitespace; anything else is an error naming the offending text and its byte offset.
    ///
    /// Repair (`OnInvalid::Repair`): every `[...]` group is read leniently (see `lenient`; a final
    /// unclosed `[` runs to the end of the text, for truncated generations); groups that still do not
    /// name a vocabulary token and all text outside brackets are skipped; if nothing remains, the
    /// `fallback` token is used. `repaired` reports whether any of this happened.
    pub fn parse(
        &self,
        text: &str,
        on_invalid: OnInvalid,
        fallback: usize,
    ) -> Result<Parsed, ParseError> {
        match on_invalid {
            OnInvalid::Error => self.parse_strict(text).map(|tokens| Parsed {
                tokens,
                repaired: false,
            }),
            OnInvalid::Repair => Ok(self.parse_repair(text, fallback)),
        }
    }

    fn parse_strict(&self, text: &str) -> Result<Vec<usize>, ParseError> {
        let mut tokens = Vec::new();
        let mut pos = 0;
        let bytes = text.as_bytes();
        while pos < text.len() {
            if bytes[pos].is_ascii_whitespace() {
                pos += 1;
                continue;
            }
            let rest = &text[pos..];
            let invalid = |what: &str| ParseError {
                message: format!(
                    "invalid action text `{}` at byte {pos}; allowed tokens: {}",
                    what,
                    self.allowed_list()
                ),
            };
            if !rest.starts_with('[') {
                let end = rest.find('[').unwrap_or(rest.len());
                return Err(invalid(rest[..end].trim_end()));
            }
            let Some(close) = rest.find(']') else {
                return Err(invalid(rest));
            };
            let group = &rest[..=close];
            match self.index_of(group) {
                Some(i) => tokens.push(i),
                None => return Err(invalid(group)),
            }
            pos += close + 1;
        }
        if tokens.is_empty() {
            return Err(ParseError {
                message: format!(
                    "no action token in {:?}; allowed tokens: {}",
                    text,
                    self.allowed_list()
                ),
            });
        }
        Ok(tokens)
    }

    fn parse_repair(&self, text: &str, fallback: usize) -> Parsed {
        let mut tokens = Vec::new();
        let mut repaired = false;
        let mut rest = text;
        loop {
            let Some(open) = rest.find('[') else {
                repaired |= !rest.trim().is_empty();
                break;
            };
            repaired |= !rest[..open].trim().is_empty();
            let after = &rest[open + 1..];
            let (inner, next, closed) = match after.find(']') {
                Some(close) => (&after[..close], &after[close + 1..], true),
                None => (after, "", false),
            };
            let exact = closed && self.index_of(&rest[open..open + inner.len() + 2]).is_some();
            match self.lenient(inner) {
                Some(i) => {
                    tokens.push(i);
                    repaired |= !exact;
                }
                None => repaired = true,
            }
            rest = next;
            if !closed {
                break;
            }
        }
        if tokens.is_empty() {
            tokens.push(fallback);
            repaired = true;
        }
        Parsed { tokens, repaired }
    }

    /// The primitives a token sequence stands for.
    // `repeat_n` needs Rust 1.82; the workspace's rust-version is 1.80.
    #[allow(clippy::manual_repeat_n)]
    pub fn expand(&self, tokens: &[usize]) -> Vec<Primitive> {
        tokens
            .iter()
            .flat_map(|&i| {
                let t = &self.tokens[i];
                std::iter::repeat(t.primitive).take(t.repeat as usize)
            })
            .collect()
    }

    /// Groups a primitive sequence into the fewest tokens: each run of one primitive is covered
    /// optimally (dynamic programming over the repeats the vocabulary offers for it, so e.g. a run
    /// of 6 with ×3 and ×4 tokens becomes ×3 ×3, not ×4 + 2 singles), larger tokens first within a
    /// run. STOP is never grouped (it ends the episode).
    pub fn compress(&self, primitives: &[Primitive]) -> Vec<usize> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < primitives.len() {
            let p = primitives[i];
            let mut j = i;
            while j < primitives.len() && primitives[j] == p {
                j += 1;
            }
            self.cover_run(p, j - i, &mut out);
            i = j;
        }
        out
    }

    fn cover_run(&self, p: Primitive, n: usize, out: &mut Vec<usize>) {
        // (repeat, token index) available for p, including the primitive itself (repeat 1).
        let mut sizes: Vec<(usize, usize)> = self
            .tokens
            .iter()
            .enumerate()
            .filter(|(_, t)| t.primitive == p && (t.repeat == 1 || p != Primitive::Stop))
            .map(|(i, t)| (t.repeat as usize, i))
            .collect();
        sizes.sort_by_key(|s| std::cmp::Reverse(s.0));
        // best[k] = fewest tokens covering k, choice[k] = the largest token achieving it.
        let mut best = vec![usize::MAX; n + 1];
        let mut choice = vec![0usize; n + 1];
        best[0] = 0;
        for k in 1..=n {
            for &(size, idx) in &sizes {
                if size <= k && best[k - size] != usize::MAX && best[k - size] + 1 < best[k] {
                    best[k] = best[k - size] + 1;
                    choice[k] = idx;
                }
            }
        }
        let mut picked = Vec::new();
        let mut k = n;
        while k > 0 {
            let idx = choice[k];
            picked.push(idx);
            k -= self.tokens[idx].repeat as usize;
        }
        picked.sort_by(|a, b| self.tokens[*b].repeat.cmp(&self.tokens[*a].repeat));
        out.extend(picked);
    }

    /// Token texts joined by single spaces.
    pub fn render(&self, tokens: &[usize]) -> String {
        tokens
            .iter()
            .map(|&i| self.tokens[i].text.as_str())
            .collect::<Vec<_>>()
            .join(" ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Primitive::*;

    #[test]
    fn default_vocabulary_texts_and_indices() {
        let v = Vocabulary::paper_default();
        let texts: Vec<&str> = v.tokens().iter().map(|t| t.text.as_str()).collect();
        assert_eq!(
            texts,
            vec![
                "[Stop]",
                "[Forward]",
                "[Right]",
                "[Left]",
                "[Up]",
                "[Down]",
                "[Up x4]",
                "[Down x4]",
                "[Forward x2]"
            ]
        );
        assert_eq!(v.index_of("[Forward x2]"), Some(8));
    }

    #[test]
    fn grouping_round_trips_by_hand() {
        let v = Vocabulary::paper_default();
        // Up ×9 → [Up x4] [Up x4] [Up]; Forward ×3 → [Forward x2] [Forward]; Left; Down ×4; Stop.
        let prims = [
            vec![Up; 9],
            vec![Forward; 3],
            vec![TurnLeft],
            vec![Down; 4],
            vec![Stop],
        ]
        .concat();
        let tokens = v.compress(&prims);
        assert_eq!(
            v.render(&tokens),
            "[Up x4] [Up x4] [Up] [Forward x2] [Forward] [Left] [Down x4] [Stop]"
        );
        assert_eq!(v.expand(&tokens), prims);
        let parsed = v.parse(&v.render(&tokens), OnInvalid::Error, 0).unwrap();
        assert_eq!(parsed.tokens, tokens);
        // Two stops stay two tokens.
        assert_eq!(v.compress(&[Stop, Stop]), vec![0, 0]);
    }

    #[test]
    fn compression_is_optimal_not_greedy() {
        let v = Vocabulary::new(&[(Up, 3), (Up, 4)]);
        let t = v.compress(&[Up; 6]);
        assert_eq!(v.render(&t), "[Up x3] [Up x3]");
        let t = v.compress(&[Up; 8]);
        assert_eq!(v.render(&t), "[Up x4] [Up x4]");
        let t = v.compress(&[Up; 7]);
        assert_eq!(v.render(&t), "[Up x4] [Up x3]");
    }

    #[test]
    fn strict_parsing_names_the_offending_text() {
        let v = Vocabulary::paper_default();
        assert_eq!(
            v.parse(" [Left][Up x4] ", OnInvalid::Error, 0)
                .unwrap()
                .tokens,
            vec![3, 6]
        );
        let e = v.parse("[Left] [Jump]", OnInvalid::Error, 0).unwrap_err();
        assert!(
            e.message.starts_with(
                "invalid action text `[Jump]` at byte 7; allowed tokens: [Stop], [Forward]"
            ),
            "{}",
            e.message
        );
        let e = v.parse("go [Left]", OnInvalid::Error, 0).unwrap_err();
        assert!(
            e.message.starts_with("invalid action text `go` at byte 0"),
            "{}",
            e.message
        );
        let e = v.parse("[up x4]", OnInvalid::Error, 0).unwrap_err();
        assert!(e.message.contains("`[up x4]`"));
        assert!(v
            .parse("   ", OnInvalid::Error, 0)
            .unwrap_err()
            .message
            .starts_with("no action token"));
        assert!(
            v.parse("[Up x3]", OnInvalid::Error, 0).is_err(),
            "x3 is not in the table"
        );
    }

    #[test]
    fn repair_rule() {
        let v = Vocabulary::paper_default();
        let repair = |t: &str| v.parse(t, OnInvalid::Repair, 0).unwrap();
        assert_eq!(
            repair("[Forward]"),
            Parsed {
                tokens: vec![1],
                repaired: false
            }
        );
        assert_eq!(repair("[up X4]").tokens, vec![6]);
        assert!(repair("[up X4]").repaired);
        assert_eq!(repair("[GO UP ×4]").tokens, vec![6]);
        assert_eq!(repair("[move forward x 2]").tokens, vec![8]);
        assert_eq!(repair("I will [Turn Left] now").tokens, vec![3]);
        assert_eq!(repair("[Jump] [Right]").tokens, vec![2]);
        assert_eq!(repair("[Down x4").tokens, vec![7], "truncated generation");
        assert_eq!(
            repair("[Up x3]"),
            Parsed {
                tokens: vec![0],
                repaired: true
            },
            "unknown repeat → fallback"
        );
        assert_eq!(
            repair("nothing here"),
            Parsed {
                tokens: vec![0],
                repaired: true
            }
        );
    }

    proptest::proptest! {
        #[test]
        fn compress_then_expand_is_the_identity(prims in proptest::collection::vec(0i64..6, 0..60)) {
            let v = Vocabulary::paper_default();
            let prims: Vec<Primitive> = prims.into_iter().map(|i| Primitive::from_index(i).unwrap()).collect();
            let tokens = v.compress(&prims);
            proptest::prop_assert_eq!(v.expand(&tokens), prims.clone());
            // Canonical: compressing the expansion again gives the same tokens; text round trips.
            proptest::prop_assert_eq!(v.compress(&v.expand(&tokens)), tokens.clone());
            if !tokens.is_empty() {
                let parsed = v.parse(&v.render(&tokens), OnInvalid::Error, 0).unwrap();
                proptest::prop_assert_eq!(parsed.tokens, tokens.clone());
            }
            // Never more tokens than primitives, and no run is left compressible.
            proptest::prop_assert!(tokens.len() <= prims.len());
        }
    }
}
