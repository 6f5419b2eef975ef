//! The dialogue between drone and commander, kept in AVDN's `[INS]` / `[QUE]` form, and the rule for
//! fitting it into a text encoder's context.
//!
//! Truncation rule: the first instruction is always kept; then the most recent question/answer
//! turns are added newest first while they fit; older turns are dropped first. If the instruction
//! alone is too long, the tokenizer cuts its end.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Turn {
    pub question: String,
    pub answer: String,
    /// The episode step at which the question was asked.
    pub step: usize,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Dialogue {
    pub instruction: String,
    pub turns: Vec<Turn>,
}

impl Dialogue {
    pub fn new(instruction: &str) -> Dialogue {
        Dialogue {
            instruction: instruction.to_string(),
            turns: Vec::new(),
        }
    }

    pub fn questions(&self) -> usize {
        self.turns.len()
    }

    fn turn_text(t: &Turn) -> String {
        format!(" [QUE] {} [INS] {}", t.question.trim(), t.answer.trim())
    }

    /// The whole dialogue: `[INS] instruction [QUE] q1 [INS] a1 …`.
    pub fn avdn_text(&self) -> String {
        let mut s = format!("[INS] {}", self.instruction.trim());
        for t in &self.turns {
            s.push_str(&Self::turn_text(t));
        }
        s
    }

    /// The dialogue as it fits in `budget` tokens by `count`, following the module's rule; also
    /// returns how many turns were dropped.
    pub fn fitted(&self, budget: usize, count: impl Fn(&str) -> usize) -> (String, usize) {
        let head = format!("[INS] {}", self.instruction.trim());
        let mut kept: Vec<String> = Vec::new();
        let mut text = head.clone();
        for t in self.turns.iter().rev() {
            let candidate_turns: String = std::iter::once(Self::turn_text(t))
                .chain(kept.iter().cloned())
                .collect();
            let candidate = format!("{head}{candidate_turns}");
            if count(&candidate) > budget {
                break;
            }
            kept.insert(0, Self::turn_text(t));
            text = candidate;
        }
        (text, self.turns.len() - kept.len())
    }

    /// Plain-text form for a language-model prompt, one line per utterance.
    pub fn transcript(&self) -> String {
        let mut s = format!("Commander: {}", self.instruction.trim());
        for t in &self.turns {
            s.push_str(&format!(
                "\nDrone: {}\nCommander: {}",
                t.question.trim(),
                t.answer.trim()
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(s: &str) -> usize {
        s.split_whitespace().count()
    }

    fn dialogue() -> Dialogue {
        let mut d = Dialogue::new("fly to the red roof");
        for i in 0..3 {
            d.turns.push(Turn {
                question: format!("where now {i}"),
                answer: format!("go north {i}"),
                step: i,
            });
        }
        d
    }

    #[test]
    fn avdn_form_interleaves_questions_and_instructions() {
        assert_eq!(
            dialogue().avdn_text(),
            "[INS] fly to the red roof [QUE] where now 0 [INS] go north 0 [QUE] where now 1 [INS] go north 1 [QUE] where now 2 [INS] go north 2"
        );
    }

    #[test]
    fn fitting_keeps_the_instruction_and_the_newest_turns() {
        let d = dialogue();
        // instruction = 6 words, each turn = 8 words.
        let (all, dropped) = d.fitted(100, words);
        assert_eq!((all.as_str(), dropped), (d.avdn_text().as_str(), 0));
        let (two, dropped) = d.fitted(6 + 16, words);
        assert_eq!(dropped, 1);
        assert_eq!(
            two,
            "[INS] fly to the red roof [QUE] where now 1 [INS] go north 1 [QUE] where now 2 [INS] go north 2"
        );
        let (none, dropped) = d.fitted(5, words);
        assert_eq!((none.as_str(), dropped), ("[INS] fly to the red roof", 3));
    }
}
