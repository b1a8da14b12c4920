"""The commands that only print what the tool knows: ``scenarios`` (the built-in scenarios and
their descriptions) and ``completion`` (a bash or zsh script generated from the parser).
"""


def cmd_completion(args, console, session):
    from drake_ibvs import completion
    from drake_ibvs.paths import SCENARIOS_DIR

    names = [p.name.removesuffix(".scenario.yaml") for p in SCENARIOS_DIR.glob("*.scenario.yaml")]
    # args.parser: the parser that read this command line (``parser.make_parser``).
    console._print(completion.SHELLS[args.shell](args.parser, names).rstrip("\n"))


def cmd_scenarios(args, console, session):
    from drake_ibvs.scenarios import builtin_scenarios, load_scenario

    listed = []
    for name in builtin_scenarios():
        description = load_scenario(name).description
        listed.append({"name": name, "description": description})
        console.result(f"{name:<26} {description}")
    console.emit(listed)
