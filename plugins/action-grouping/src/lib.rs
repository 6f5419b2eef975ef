//! aeronav action-grouping plugin (cdylib loaded at run time through the plugin ABI): the CityNav
//! action vocabulary of the map-grounded small-VLM paper, with composite tokens.
//!
//! Primitives (CityNav order): STOP, FORWARD 5 m, TURN_RIGHT 30°, TURN_LEFT 30°, UP 2 m, DOWN 2 m,
//! written `[Stop]`, `[Forward]`, `[Right]`, `[Left]`, `[Up]`, `[Down]`; composites (default
//! UP×4, DOWN×4, FORWARD×2, configurable) written `[Up x4]`, `[Down x4]`, `[Forward x2]`. The plugin
//! parses decoded text into primitive actions (invalid text is an error, or is repaired by a
//! documented rule), compresses primitive sequences into grouped tokens (training data), expands
//! tokens, exposes the allowed-token set for constrained decoding, and keeps the history buffer of
//! H = 16 decisions that is emptied when full (sliding window as an option).
//!
//! The math lives in [`vocab`] and [`history`]; [`ActionGrouping`] adapts it, one operation per
//! `op` input. Tensor contracts: `plugins/README.md`.

pub mod history;
pub mod vocab;

use aeronav_plugin_sdk::{
    export_plugin, Config, Dim, Inputs, Outputs, Plugin, PluginError, PluginKind,
};
use history::{History, HistoryMode};
use vocab::{OnInvalid, Primitive, Vocabulary};

/// Which parsed tokens a decision executes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Execute {
    /// Only the final token (the paper: the last predicted token is the action).
    Last,
    /// Every token, in order.
    All,
}

#[derive(Debug, Clone, PartialEq)]
pub struct GroupingConfig {
    pub vocabulary: Vocabulary,
    pub forward_m: f64,
    pub turn_deg: f64,
    pub vertical_m: f64,
    pub execute: Execute,
    pub on_invalid: OnInvalid,
    pub fallback: usize,
    pub history_size: usize,
    pub history_mode: HistoryMode,
}

impl GroupingConfig {
    pub fn from_json(value: &serde_json::Value) -> Result<GroupingConfig, PluginError> {
        let c = Config::new(value)?;
        let composites = match c.opt_object_array("composites")? {
            None => vec![
                (Primitive::Up, 4),
                (Primitive::Down, 4),
                (Primitive::Forward, 2),
            ],
            Some(items) => {
                let mut list: Vec<(Primitive, u32)> = Vec::new();
                for (i, item) in items.into_iter().enumerate() {
                    let names = ["forward", "right", "left", "up", "down"];
                    let action = item.choice("action", &names, "")?;
                    if action.is_empty() {
                        return Err(
                            item.error("action", format!("missing; one of {}", names.join(", ")))
                        );
                    }
                    let primitive = Primitive::from_config_name(action).expect("listed name");
                    let repeat = item.usize_in("repeat", 0, 2, 64)? as u32;
                    item.finish()?;
                    if list.contains(&(primitive, repeat)) {
                        return Err(PluginError::config(
                            format!("composites[{i}]"),
                            format!("{action} ×{repeat} is listed twice"),
                        ));
                    }
                    list.push((primitive, repeat));
                }
                list
            }
        };
        let vocabulary = Vocabulary::new(&composites);
        let execute = match c.choice("execute", &["last", "all"], "last")? {
            "last" => Execute::Last,
            _ => Execute::All,
        };
        let on_invalid = match c.choice("on_invalid", &["error", "repair"], "error")? {
            "error" => OnInvalid::Error,
            _ => OnInvalid::Repair,
        };
        let fallback_text = c.opt_str("fallback")?.unwrap_or("[Stop]");
        let fallback = vocabulary.index_of(fallback_text).ok_or_else(|| {
            c.error(
                "fallback",
                format!(
                    "\"{fallback_text}\" is not a token of the vocabulary ({})",
                    vocabulary.render(&(0..vocabulary.len()).collect::<Vec<_>>())
                ),
            )
        })?;
        let history_mode = match c.choice("history_mode", &["reset", "sliding"], "reset")? {
            "reset" => HistoryMode::Reset,
            _ => HistoryMode::Sliding,
        };
        let cfg = GroupingConfig {
            vocabulary,
            forward_m: c.positive_f64("forward_m", 5.0)?,
            turn_deg: c.positive_f64("turn_deg", 30.0)?,
            vertical_m: c.positive_f64("vertical_m", 2.0)?,
            execute,
            on_invalid,
            fallback,
            history_size: c.usize_in("history_size", 16, 1, 4096)?,
            history_mode,
        };
        c.finish()?;
        Ok(cfg)
    }

    /// (forward metres, clockwise turn degrees, up metres) of each primitive, in CityNav order.
    pub fn primitive_deltas(&self) -> [[f64; 3]; 6] {
        let (f, t, v) = (self.forward_m, self.turn_deg, self.vertical_m);
        [
            [0.0, 0.0, 0.0],
            [f, 0.0, 0.0],
            [0.0, t, 0.0],
            [0.0, -t, 0.0],
            [0.0, 0.0, v],
            [0.0, 0.0, -v],
        ]
    }
}

/// The action-grouping plugin.
pub struct ActionGrouping {
    cfg: GroupingConfig,
    history: History,
}

const OPS: [&str; 7] = [
    "step",
    "parse",
    "history",
    "compress",
    "expand",
    "vocabulary",
    "reset_history",
];

impl ActionGrouping {
    pub fn new(cfg: GroupingConfig) -> ActionGrouping {
        ActionGrouping {
            history: History::new(cfg.history_size, cfg.history_mode),
            cfg,
        }
    }

    pub fn config(&self) -> &GroupingConfig {
        &self.cfg
    }

    fn parse(
        &self,
        inputs: &Inputs<'_>,
        out: &mut Outputs,
    ) -> Result<(usize, Vec<usize>), PluginError> {
        let text = inputs.text("text")?;
        let v = &self.cfg.vocabulary;
        let parsed = v
            .parse(text, self.cfg.on_invalid, self.cfg.fallback)
            .map_err(|e| PluginError::input("text", e.message))?;
        let executed: &[usize] = match self.cfg.execute {
            Execute::Last => &parsed.tokens[parsed.tokens.len() - 1..],
            Execute::All => &parsed.tokens,
        };
        let prims: Vec<i64> = v.expand(executed).iter().map(|p| p.index()).collect();
        let tokens: Vec<i64> = parsed.tokens.iter().map(|&t| t as i64).collect();
        out.put::<i64>("tokens", &[tokens.len()], &tokens)?;
        out.put::<i64>("primitives", &[prims.len()], &prims)?;
        let last = *parsed
            .tokens
            .last()
            .expect("a parse has at least one token");
        out.scalar::<i64>("executed_token", last as i64)?;
        out.scalar::<u8>("repaired", parsed.repaired as u8)?;
        Ok((last, parsed.tokens))
    }

    fn write_history(&self, was_reset: bool, out: &mut Outputs) -> Result<(), PluginError> {
        let h = self.history.capacity();
        let tokens = out.alloc::<i64>("history_tokens", &[h])?;
        tokens.fill(-1);
        for (dst, e) in tokens.iter_mut().zip(self.history.entries()) {
            *dst = e.token;
        }
        let steps = out.alloc::<i64>("history_steps", &[h])?;
        steps.fill(-1);
        for (dst, e) in steps.iter_mut().zip(self.history.entries()) {
            *dst = e.step;
        }
        out.scalar::<i64>("history_len", self.history.len() as i64)?;
        out.scalar::<u8>("history_reset", was_reset as u8)
    }

    fn token_indices(&self, inputs: &Inputs<'_>) -> Result<Vec<usize>, PluginError> {
        let t = inputs.tensor::<i64>("tokens", &[Dim::Any])?;
        let n = self.cfg.vocabulary.len();
        t.data
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                usize::try_from(v).ok().filter(|&u| u < n).ok_or_else(|| {
                    PluginError::input(
                        "tokens",
                        format!("element {i} is {v}, not a token index in 0..{n}"),
                    )
                })
            })
            .collect()
    }
}

impl Plugin for ActionGrouping {
    const KIND: PluginKind = PluginKind::ActionGrouping;
    const ID: &'static str = "aeronav.action_grouping";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");

    fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
        Ok(ActionGrouping::new(GroupingConfig::from_json(config)?))
    }

    fn reset(&mut self) {
        self.history.clear();
    }

    fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        let op = inputs.op(&OPS, "step")?;
        let v = &self.cfg.vocabulary;
        match op {
            "step" => {
                inputs.reject_unknown(&["text"])?;
                let (executed, _) = self.parse(inputs, out)?;
                let was_reset = self.history.push(executed as i64);
                self.write_history(was_reset, out)
            }
            "parse" => {
                inputs.reject_unknown(&["text"])?;
                self.parse(inputs, out).map(|_| ())
            }
            "history" => {
                inputs.reject_unknown(&[])?;
                self.write_history(false, out)
            }
            "reset_history" => {
                inputs.reject_unknown(&[])?;
                let was_reset = !self.history.is_empty();
                self.history.clear();
                self.write_history(was_reset, out)
            }
            "compress" => {
                inputs.reject_unknown(&["primitives"])?;
                let p = inputs.tensor::<i64>("primitives", &[Dim::Any])?;
                let prims = p
                    .data
                    .iter()
                    .enumerate()
                    .map(|(i, &x)| {
                        Primitive::from_index(x).ok_or_else(|| {
                            PluginError::input(
                                "primitives",
                                format!("element {i} is {x}, not a primitive in 0..=5"),
                            )
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let tokens = v.compress(&prims);
                let as_i64: Vec<i64> = tokens.iter().map(|&t| t as i64).collect();
                out.put::<i64>("tokens", &[as_i64.len()], &as_i64)?;
                out.text("text", &v.render(&tokens))
            }
            "expand" => {
                inputs.reject_unknown(&["tokens"])?;
                let tokens = self.token_indices(inputs)?;
                let prims: Vec<i64> = v.expand(&tokens).iter().map(|p| p.index()).collect();
                out.put::<i64>("primitives", &[prims.len()], &prims)
            }
            _ => {
                inputs.reject_unknown(&[])?;
                let texts: Vec<&str> = v.tokens().iter().map(|t| t.text.as_str()).collect();
                out.text("token_text", &texts.join("\n"))?;
                let prim: Vec<i64> = v.tokens().iter().map(|t| t.primitive.index()).collect();
                out.put::<i64>("token_primitive", &[prim.len()], &prim)?;
                let rep: Vec<i64> = v.tokens().iter().map(|t| t.repeat as i64).collect();
                out.put::<i64>("token_repeat", &[rep.len()], &rep)?;
                let deltas: Vec<f64> = self
                    .cfg
                    .primitive_deltas()
                    .iter()
                    .flatten()
                    .copied()
                    .collect();
                out.put::<f64>("primitive_delta", &[6, 3], &deltas)?;
                out.scalar::<i64>("history_size", self.cfg.history_size as i64)
            }
        }
    }
}

export_plugin!(ActionGrouping);
