"""The local planner (controller) server's parts: the plugin interface and plugins, the core that owns
the loop and safety, and an in-process driver."""
