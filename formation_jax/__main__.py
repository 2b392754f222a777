from ._cli.main import command

command()
