// The eel extension's client: starts `eelc lsp` (the setting `eel.server.path`, by
// default `eelc` on the PATH) for .eel files. Plain JavaScript: nothing to build;
// `npm install` fetches vscode-languageclient (docs/editors.md).
'use strict';

const vscode = require('vscode');
const { LanguageClient } = require('vscode-languageclient/node');

let client;

function activate(context) {
  const config = vscode.workspace.getConfiguration('eel');
  const command = config.get('server.path') || 'eelc';
  const args = [...(config.get('server.extraArgs') || []), 'lsp'];
  const serverOptions = {
    run: { command, args },
    debug: { command, args },
  };
  const clientOptions = {
    documentSelector: [
      { scheme: 'file', language: 'eel' },
      { scheme: 'untitled', language: 'eel' },
    ],
  };
  client = new LanguageClient('eel', 'eel language server', serverOptions, clientOptions);
  context.subscriptions.push(client);
  return client.start();
}

function deactivate() {
  return client ? client.stop() : undefined;
}

module.exports = { activate, deactivate };
