"""The `lasp` command line."""
import argparse


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lasp")
    parser.parse_args(argv)
    return 0
