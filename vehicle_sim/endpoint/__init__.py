"""The vehicle's MAVLink behaviour without sockets or asyncio: the link (parse, verify, route,
answer), message handlers, commands, telemetry streams and their schedule, the parameter protocol,
counters. The asyncio shell (vehicle_sim.fleet, control_port, cli) feeds it datagrams and a clock."""
