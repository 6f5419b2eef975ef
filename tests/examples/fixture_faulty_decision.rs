//! Test fixture: a decision plugin (id `test.faulty_decision`) that moves 10 m north every step,
//! except at step `at` (0-based, counted since the last reset), where it returns the fault its
//! configuration names: `{"fault": "nan_target" | "short_target" | "panic", "at": 2}`. The
//! navigator must turn each into an error naming the plugin and the tensor, keep the episode's
//! record, and go on deciding at the next step.

use aeronav_plugin_sdk::{Config, Inputs, Outputs, Plugin, PluginError, PluginKind};

struct FaultyDecision {
    fault: String,
    at: usize,
    steps: usize,
}

impl Plugin for FaultyDecision {
    const KIND: PluginKind = PluginKind::Decision;
    const ID: &'static str = "test.faulty_decision";
    const VERSION: &'static str = "0.0.1";

    fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
        let c = Config::new(config)?;
        let fault = c
            .choice(
                "fault",
                &["nan_target", "short_target", "panic"],
                "nan_target",
            )?
            .to_string();
        let at = c.usize("at", 2)?;
        // Whatever else the manifest or a test's overrides give is ignored.
        Ok(FaultyDecision {
            fault,
            at,
            steps: 0,
        })
    }

    fn reset(&mut self) {
        self.steps = 0;
    }

    fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        let pose = inputs.vector::<f64>("pose", 4)?;
        let step = self.steps;
        self.steps += 1;
        let mut target = vec![pose[0], pose[1] + 10.0, pose[2], pose[3]];
        if step == self.at {
            match self.fault.as_str() {
                "nan_target" => target[1] = f64::NAN,
                "short_target" => target.truncate(3),
                _ => panic!("fixture panic at step {step}"),
            }
        }
        out.scalar::<i64>("decision", 0)?;
        out.scalar::<i64>("reason", 0)?;
        let n = target.len();
        out.put::<f64>("target", &[n], &target)?;
        out.scalar::<f32>("stop_prob", 0.0)?;
        out.scalar::<f32>("progress", 0.5)
    }
}

aeronav_plugin_sdk::export_plugin!(FaultyDecision);
