from deltabench.app.main import entry

entry()
