//! 9. The figures, full length (ignored in the default suite).

use super::*;

/// The full-length runs, one after the other, then the figures table:
/// `cargo test --release --test reliability -- --ignored --nocapture figures`
#[test]
#[ignore = "full length (about 8 minutes): cargo test --release --test reliability -- --ignored --nocapture figures"]
pub(crate) fn figures() {
    let _g = serial();
    let mut rows = Vec::new();
    type Scenario = fn(&Len) -> Row;
    let all: [(&str, Scenario); 16] = [
        ("flood", flood),
        ("shim", shim_restarts),
        ("hang", hung_calls),
        ("state", state_faults),
        ("qtable", qtable_swaps),
        ("kill", daemon_kills),
        ("soak", soak),
        ("security", security),
        ("sockets", socket_attacks),
        ("ownership", ownership),
        ("fifos", fifos),
        ("outputs", cli_outputs),
        ("bombs", decode_bombs),
        ("cmdclose", closing_command_peers),
        ("sigstop", stopped_simulator),
        ("logs", forged_log_lines),
    ];
    // SAR_FIGURES=flood,soak runs only those.
    let only = std::env::var("SAR_FIGURES").ok();
    for (name, f) in all {
        if only
            .as_deref()
            .is_some_and(|o| !o.split(',').any(|x| x == name))
        {
            continue;
        }
        let r = f(&FULL);
        eprintln!("{}", row_line(&r));
        rows.push(r);
    }
    let t = table(&rows, "full length");
    eprintln!("{t}");
}
