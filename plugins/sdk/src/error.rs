use aeronav_plugin_abi::Status;

/// Why a plugin call failed. The variant decides the status code the host receives; the message
/// is what the host's `last_error` returns.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PluginError {
    /// The configuration JSON does not parse.
    #[error("invalid configuration: the JSON text does not parse: {0}")]
    ConfigSyntax(String),
    /// A configuration field is missing, of the wrong type, out of range or unknown.
    #[error("invalid configuration: field `{field}`: {message}")]
    Config { field: String, message: String },
    /// A named input tensor is missing or wrong.
    #[error("input tensor `{tensor}`: {message}")]
    Input { tensor: String, message: String },
    /// The inputs as a whole are wrong (e.g. two tensors disagree, or an unknown `op`).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A null pointer or impossible length at the boundary.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// Valid inputs, but no result could be computed.
    #[error("{0}")]
    Failed(String),
}

impl PluginError {
    pub fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        PluginError::Config {
            field: field.into(),
            message: message.into(),
        }
    }

    pub fn input(tensor: impl Into<String>, message: impl Into<String>) -> Self {
        PluginError::Input {
            tensor: tensor.into(),
            message: message.into(),
        }
    }

    pub fn invalid_input(message: impl Into<String>) -> Self {
        PluginError::InvalidInput(message.into())
    }

    pub fn failed(message: impl Into<String>) -> Self {
        PluginError::Failed(message.into())
    }

    /// The status code this error crosses the boundary as.
    pub fn status(&self) -> Status {
        match self {
            PluginError::ConfigSyntax(_) | PluginError::Config { .. } => Status::InvalidConfig,
            PluginError::Input { .. } | PluginError::InvalidInput(_) => Status::InvalidInput,
            PluginError::InvalidArgument(_) => Status::InvalidArgument,
            PluginError::Failed(_) => Status::Failed,
        }
    }
}
