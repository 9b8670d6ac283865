"""The embedded synthetic world: navtrain / navtest-like logs, maps and sensors written in
NAVSIM's formats, so every command runs offline. Everything it writes is labelled synthetic."""
