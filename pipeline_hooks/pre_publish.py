"""Pre-publish check for shell-driven pipelines: exits 1 with one line per problem, 0 when clean.

    python pipeline_hooks/pre_publish.py SCENE.usda
"""

import sys


def main(argv):
    if len(argv) != 1:
        print("usage: pre_publish.py SCENE", file=sys.stderr)
        return 2
    from matfuse_usd.hooks import validate  # after the usage check: a wrong call costs no USD
    from matfuse_usd.usd.scene import SceneError, open_scene
    try:
        problems = validate(open_scene(argv[0]))
    except SceneError as err:
        problems = [str(err)]
    for problem in problems:
        print(problem, file=sys.stderr)
    print(f"{argv[0]}: {'ok' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
