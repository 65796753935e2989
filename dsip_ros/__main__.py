"""``python -m dsip_ros`` = ``dsip``."""

from dsip_ros.cli import main

raise SystemExit(main())
