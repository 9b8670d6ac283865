"""``python -m navsafe ...``: the same CLI as the ``navsafe`` command."""

from navsafe.cli import main

if __name__ == "__main__":
    main()
