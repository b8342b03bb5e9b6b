"""Running the system: the processes, the router they meet at, the launch and the demo."""
