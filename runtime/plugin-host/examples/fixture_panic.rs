//! Test fixture: an SDK plugin that panics where its configuration says (`{"panic_in": "create" |
//! "process" | "reset" | "destroy"}`), to show that every panic comes back as an error status.

use aeronav_plugin_sdk::{export_plugin, Config, Inputs, Outputs, Plugin, PluginError, PluginKind};

pub struct Panicky {
    panic_in: &'static str,
    steps: i64,
}

impl Plugin for Panicky {
    const KIND: PluginKind = PluginKind::Decision;
    const ID: &'static str = "test.panicky";
    const VERSION: &'static str = "0.0.1";

    fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
        let c = Config::new(config)?;
        let panic_in = c.choice(
            "panic_in",
            &["create", "process", "reset", "destroy", "none"],
            "process",
        )?;
        c.finish()?;
        if panic_in == "create" {
            panic!("deliberate panic in create");
        }
        Ok(Panicky { panic_in, steps: 0 })
    }

    fn reset(&mut self) {
        if self.panic_in == "reset" {
            panic!("deliberate panic in reset");
        }
        self.steps = 0;
    }

    fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        // Panics on the step whose `trigger` input is non-zero, so that a test can first see a
        // good step, then a panic, then the poisoned state, then recovery after reset.
        let trigger = inputs.scalar::<i64>("trigger")?;
        if self.panic_in == "process" && trigger != 0 {
            let v: Vec<i64> = Vec::new();
            let _ = v[trigger as usize]; // an index out of bounds, like a real bug
        }
        self.steps += 1;
        out.scalar::<i64>("steps", self.steps)
    }
}

impl Drop for Panicky {
    fn drop(&mut self) {
        if self.panic_in == "destroy" {
            panic!("deliberate panic in destroy");
        }
    }
}

export_plugin!(Panicky);
