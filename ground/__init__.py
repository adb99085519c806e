"""Ground station: setpoints, ACM timelines, failure injection, parameters, tlog recording, analysis."""
