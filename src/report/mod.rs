//! What a run leaves behind: its folder, log, summary, frames and animations ([`output`]) and
//! the paper's figures drawn from the log ([`plot`]).

pub mod output;
pub mod plot;
