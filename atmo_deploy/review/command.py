"""``atmo-deploy review FLIGHT.mcap [B.mcap ...] -o review.html``: the flight-review page.

One log gives the review page of that flight; several give a comparison page that overlays
them. ``--video FILE.mp4`` embeds a rendered video, ``--render`` renders one from the log first
(``atmo-hil render``), ``--no-sysid`` skips the fit of T_m and latency.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from atmo_deploy.errors import AtmoError
from atmo_deploy.vehicle import load_vehicle


def add_review_parser(sub: argparse._SubParsersAction) -> None:
    """Add the ``review`` subcommand to ``atmo-deploy``'s parser."""
    review = sub.add_parser("review", help="write the flight-review page (HTML) of flight logs",
                            description=__doc__.split("\n")[0])
    review.add_argument("logs", nargs="+", type=Path, metavar="FLIGHT.mcap",
                        help="flight logs (runtime logs or atmo-hil ground truth); two or more "
                             "give a comparison")
    review.add_argument("-o", "--output", type=Path, default=Path("review.html"),
                        help="the HTML page to write (default review.html)")
    review.add_argument("--video", type=Path, help="an MP4 to embed (atmo-hil render)")
    review.add_argument("--truth", type=Path, metavar="TRUTH.mcap",
                        help="the emulator's ground-truth log of the same flight, overlaid")
    review.add_argument("--render", action="store_true",
                        help="render the video of the (first) log and embed it")
    review.add_argument("--no-sysid", dest="sysid", action="store_false",
                        help="skip the fit of T_m and latency")
    review.add_argument("--vehicle", help="vehicle.yaml (default: the ATMO defaults)")
    review.set_defaults(handler=run_review)


def write_review(logs: list[Path], output: Path, video: Path | None = None,
                 render: bool = False, sysid: bool = True, vehicle_path: str | None = None,
                 video_source: str | None = None, truth_log: Path | None = None) -> Path:
    """Write the review page of ``logs`` (comparison when several) to ``output``;
    ``video_source`` says what ``video`` replays when it was rendered from another log;
    ``truth_log`` is overlaid on the (first) flight."""
    # bokeh and the page code load here, not with `atmo-deploy` itself (0.45 s per start)
    from atmo_deploy.review.flight import load_flight
    from atmo_deploy.review.page import (
        comparison_page,
        fit_sysid,
        flight_page,
        replay_source,
        write_page,
    )

    if output.suffix.lower() not in (".html", ".htm"):
        raise AtmoError(f"the review page must be an .html file, got {output}")
    if video is not None and not video.is_file():
        raise AtmoError(f"--video {video}: no such file")
    if video is not None and render:
        raise AtmoError("--video and --render exclude each other")
    vehicle = load_vehicle(vehicle_path)
    flights = [load_flight(path, truth_log if index == 0 else None)
               for index, path in enumerate(logs)]
    with tempfile.TemporaryDirectory(prefix="atmo-review-") as folder:
        if render:
            from atmo_deploy.hil.render import render_flight

            video = render_flight(flights[0], Path(folder) / f"{flights[0].name}.mp4",
                                  vehicle).path
            video_source = replay_source(flights[0])
        if len(flights) > 1:
            text = comparison_page(flights, video)
        else:
            section = fit_sysid(flights[0], vehicle) if sysid else None
            text = flight_page(flights[0], vehicle, section, video, video_source)
        return write_page(text, output)


def run_review(args: argparse.Namespace) -> int:
    """The ``review`` subcommand."""
    path = write_review(args.logs, args.output, args.video, args.render, args.sysid,
                        args.vehicle, truth_log=args.truth)
    print(f"review page: {path}")
    return 0
